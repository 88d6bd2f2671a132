"""A training run's directory, shared by the trainers (``ppo``, ``dagger``): one writer at a time (``RunLock``),
files replaced atomically (``atomic_save``, ``atomic_write``), CSV logs that a resumed run continues without
repeating a row (``CsvLog``), and PPO's logs: progress.csv, eval.csv, TensorBoard and, with ``--track``, W&B
(``Logs``). A kill at any instant leaves each file either as it was or as it is meant to be.
"""

import csv
import fcntl
import os
import shutil
import uuid
from dataclasses import asdict
from pathlib import Path

import torch
from torch.utils.tensorboard import SummaryWriter

from asymdex_ms.cli import UserError


def atomic_save(obj, path: Path):
    """``torch.save`` to a temporary file, then renamed over ``path``: a kill mid-save leaves the old file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def atomic_write(path: Path, text: str):
    tmp = Path(path).with_suffix(Path(path).suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def keep_periodic(checkpoints: Path, update: int, keep: int):
    """Copy ``latest.pt`` to ``update_<n>.pt`` and remove all but the newest ``keep`` such copies."""
    copy = checkpoints / f"update_{update:06d}.pt"
    shutil.copyfile(checkpoints / "latest.pt", copy.with_suffix(".pt.tmp"))
    os.replace(copy.with_suffix(".pt.tmp"), copy)
    for old in sorted(checkpoints.glob("update_*.pt"))[:-keep]:
        old.unlink()


class RunLock:
    """An exclusive lock on a run dir, held while a trainer writes it: a second trainer is refused."""

    def __init__(self, run_dir: Path):
        self.file = open(run_dir / ".lock", "a+")  # noqa: SIM115  (held until ``release``)
        try:
            fcntl.flock(self.file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.file.seek(0)
            holder = self.file.read().strip() or "?"
            self.file.close()
            raise UserError(
                f"{run_dir} is in use by another trainer (pid {holder}); wait for it to stop, or pick "
                "another --exp-name"
            ) from None
        self.file.seek(0)
        self.file.truncate()
        self.file.write(str(os.getpid()))
        self.file.flush()

    def release(self):
        fcntl.flock(self.file, fcntl.LOCK_UN)
        self.file.close()


class CsvLog:
    """A CSV log open for appending, a row flushed as it is written. It keeps the rows whose ``key`` column is
    below ``keep_below`` (``kept``) and drops the rest: those a resumed run redoes, and a row a kill cut short."""

    def __init__(self, path: Path, fields: list, key: str, keep_below: int):
        self.kept = []
        if keep_below > 0 and path.exists():
            with open(path, newline="") as f:
                self.kept = [r for r in csv.DictReader(f) if (r.get(key) or "").isdigit() and int(r[key]) < keep_below]
        tmp = path.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="") as f:
            rows = csv.DictWriter(f, fieldnames=fields)
            rows.writeheader()
            rows.writerows({k: r.get(k, "") for k in fields} for r in self.kept)
        os.replace(tmp, path)
        self.file = open(path, "a", newline="")  # noqa: SIM115  (open for the run's life, closed by ``close``)
        self.rows = csv.DictWriter(self.file, fieldnames=fields)

    def write(self, row: dict):
        self.rows.writerow(row)
        self.file.flush()

    def close(self):
        self.file.close()


class Logs:
    """PPO's progress.csv (a row an update), eval.csv (a row an evaluation) and TensorBoard, under the names
    CleanRL logs. A fresh run starts them anew; a resumed run drops what was logged after its checkpoint (updates
    lost to a kill), so no update appears twice."""

    fields = [
        "global_step",
        "update",
        "return",
        "success_once",
        "episode_length",
        "episodes",
        "kl",
        "lr",
        "policy_loss",
        "value_loss",
        "entropy",
        "clipfrac",
        "explained_variance",
        "steps_per_s",
    ]

    eval_fields = ["global_step", "update", "success_rate", "success_rate_se", "return", "episodes"]

    def __init__(self, run_dir: Path, update: int, global_step: int, args):
        if update == 0:  # a run dir with no checkpoint holds no run: nothing of a failed start is continued
            for stale in [*run_dir.glob("events.out.tfevents.*"), run_dir / "wandb_id.txt"]:
                stale.unlink(missing_ok=True)
        self.progress = CsvLog(run_dir / "progress.csv", self.fields, "update", update + 1)
        self.evals = CsvLog(run_dir / "eval.csv", self.eval_fields, "update", update + 1)
        self.wandb = start_wandb(args, run_dir) if args.track else None  # before the writer, which it mirrors
        self.writer = SummaryWriter(str(run_dir), purge_step=global_step + 1 if update > 0 else None)

    def write(self, row: dict, rollout_steps_per_s: float):
        self.progress.write(row)
        for k, v in row.items():
            if v != "" and k not in ("global_step", "update"):
                self.writer.add_scalar(f"train/{k}", v, row["global_step"])
        self.writer.add_scalar("train/rollout_steps_per_s", rollout_steps_per_s, row["global_step"])

    def write_eval(self, global_step: int, update: int, result: dict):
        row = dict(
            global_step=global_step,
            update=update,
            success_rate=result["success_rate"],
            success_rate_se=result["success_rate_se"],
            episodes=result["episodes"],
        )
        row["return"] = result["mean_return"]
        self.evals.write(row)
        self.writer.add_scalar("eval/success_rate", result["success_rate"], global_step)
        self.writer.add_scalar("eval/return", result["mean_return"], global_step)

    def close(self, completed: bool):
        """Close the logs; a W&B run that did not finish (an error, Ctrl-C, SIGTERM) is marked failed (exit code 1)
        until a resume continues it."""
        self.writer.close()
        self.progress.close()
        self.evals.close()
        if self.wandb is not None:
            self.wandb.finish(exit_code=0 if completed else 1)


def start_wandb(args, run_dir: Path):
    """A W&B run mirroring the run dir's TensorBoard events (CleanRL's ``sync_tensorboard``), its id kept in the run
    dir so that a resumed run continues the same W&B run."""
    import wandb

    id_file = run_dir / "wandb_id.txt"
    if not id_file.exists():
        atomic_write(id_file, uuid.uuid4().hex[:12])
    return wandb.init(
        project=args.wandb_project,
        entity=args.wandb_entity,
        group=args.wandb_group,
        name=args.exp_name if args.wandb_group is None else f"{args.wandb_group}/{args.exp_name}",
        id=id_file.read_text().strip(),
        resume="allow",
        config=asdict(args),
        dir=str(run_dir),
        sync_tensorboard=True,
        monitor_gym=False,
        save_code=False,
    )
