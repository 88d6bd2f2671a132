"""The paper's grids from one command: each trial one training run of this project's trainers, run as Ray tasks.

    python -m asymdex_ms.experiments table1 --seeds 2 --total-timesteps 100000 --out experiments/table1
    python -m asymdex_ms.experiments table2 --out experiments/table2
    python -m asymdex_ms.experiments arm --spaces sym asymdex --out experiments/arm
    python -m asymdex_ms.experiments table1 --config table1_paper --ray-address auto

Grids: ``table1`` is Table 1 (the four Shadow tasks x the four spaces, each trial an ``asymdex_ms.ppo`` run),
``table2`` Table 2 (the tasks with a two-stage config x the methods, each trial a ``grasp.two_stage`` run: its
stages trained, then the pipeline evaluated from the table), ``arm`` the three arm tasks x the spaces. A trial is
(task, space or method, seed): its own run dir ``<out>/trials/<task>__<variant>__<seed>/`` with its checkpoints.
Without ``--ray-address`` a local Ray is started for the grid, with one trial per free core by default (each trial
declares ``--num-envs`` CPUs, and a GPU fraction on the GPU sim); with it the trials go to that cluster.

Rerunning the same command resumes: a trial with a result is skipped, one with a checkpoint continues from it. So
a grid survives Ctrl-C, a lost node or a preempted job, provided ``--out`` is a path every node sees (a shared
file system): that is all a trial needs besides Ray. Within a run, Ray reruns a trial whose process or node died
(``--max-retries`` times), and the rerun continues from the trial's checkpoint in the same way. Results
(evaluations and curves) come back through Ray, so the tables are written by the driver even where the nodes
share nothing; only resuming needs the shared path.

When trials finish, each is evaluated (the deterministic policy, ``--eval-episodes`` episodes, seeds
seed+10000... for every space alike), and the grid writes ``<grid>.md`` and ``<grid>.csv`` (rows tasks, columns
spaces or methods, the success rate's mean +- std over seeds in %, the best of each row in bold) and per task
``<task>.png``: the learning curves (rollout success and return vs env steps, mean +- std over seeds), as the
paper's Fig. 4. The paper reports five seeds; ``asymdex_ms/configs/experiments/`` holds its grids' settings
(``--config table1_paper``, ``arm_paper``, ``table1_cpu``).
"""

import csv
import importlib.util
import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import tyro

from asymdex_ms import cli, configs, ppo
from asymdex_ms.cli import UserError
from asymdex_ms.envs.registry import asymdex_env_ids
from asymdex_ms.envs.spaces import SPACES

GRIDS = ("table1", "table2", "arm")
# Table 2's column names for the methods of the shipped two-stage configs
METHOD_NAMES = {"monolithic": "Monolithic", "2-stage-sym": "2-stage-sym", "asymdex": "AsymDex"}


def grid_tasks(grid: str, two_stage_configs: str = str(configs.TWO_STAGE)) -> list:
    """Table 1's tasks are the floating-hand ones and ``arm`` the arm tasks (both from the registered envs);
    Table 2's are those with a two-stage config."""
    if grid == "table2":
        return sorted(path.stem for path in Path(two_stage_configs).glob("*.json"))
    from mani_skill.utils.registration import REGISTERED_ENVS

    from asymdex_ms.envs.arm_bimanual import ArmBimanualEnv

    arm = {i for i in asymdex_env_ids() if issubclass(REGISTERED_ENVS[i].cls, ArmBimanualEnv)}
    return sorted(arm) if grid == "arm" else sorted(set(asymdex_env_ids()) - arm)


def column_name(grid: str, variant: str) -> str:
    return METHOD_NAMES.get(variant, variant) if grid == "table2" else SPACES[variant].paper_name


@dataclass
class Args:
    grid: tyro.conf.Positional[Literal["table1", "table2", "arm"]]
    """which grid: table1 (Shadow tasks x spaces), table2 (two-stage tasks x methods), arm (arm tasks x spaces)"""
    tasks: list[str] | None = None
    """tasks of the grid to run (default: all of it)"""
    spaces: list[str] = field(default_factory=lambda: list(SPACES))
    """table1, arm: the spaces to compare"""
    methods: list[str] = field(default_factory=lambda: list(METHOD_NAMES))
    """table2: the methods to compare (as named in the two-stage configs)"""
    two_stage_configs: str = str(configs.TWO_STAGE)
    """table2: the folder of two-stage configs, one <env-id>.json per task (default: the packaged ones)"""
    seeds: int = 3
    """seeds per (task, space): 1, 2, ..."""
    total_timesteps: int = 100_000
    """env steps per trial"""
    num_envs: int = 1
    """envs per trial (CPU: worker processes, so CPUs the trial declares to Ray)"""
    num_steps: int | None = None
    """rollout length per env per update (default: the trainer's)"""
    sim_backend: Literal["cpu", "gpu"] = "cpu"
    """ManiSkill's sim for the trials"""
    gpus_per_trial: float = 0.25
    """with --sim-backend gpu: the GPU fraction each trial declares"""
    eval_episodes: int = 20
    """deterministic episodes evaluated per finished trial"""
    eval_freq: int = 0
    """also evaluate during training every this many updates (the trainer's --eval-freq; 0: never)"""
    ray_address: str | None = None
    """an existing Ray cluster (e.g. auto); default: a local Ray started for the grid"""
    max_retries: int = 3
    """Ray reruns a trial whose process or node died (lost, preempted, out of memory) up to this many times, from
    its last checkpoint where --out is shared; a trial that raises an error is not rerun"""
    max_parallel: int | None = None
    """local Ray: CPUs it may use (default: every core)"""
    out: str = "experiments"
    """where trial run dirs, tables and curves go (on a shared path for a cluster)"""
    track: bool = False
    """log every trial to Weights & Biases too (pip install wandb), grouped by the grid; TensorBoard is always
    written in each trial's run dir"""
    wandb_project: str = "asymdex_ms"
    """with --track: the W&B project"""
    wandb_entity: str | None = None
    """with --track: the W&B entity"""
    config: str | None = None
    """a JSON file of these settings, or a packaged one by name (table1_paper, arm_paper, table1_cpu); flags given
    override it"""


@dataclass(frozen=True)
class Trial:
    task: str
    variant: str  # a space (table1, arm) or a two-stage method (table2)
    seed: int

    @property
    def name(self) -> str:
        return f"{self.task}__{self.variant}__{self.seed}"


def run_trial(trial: Trial, settings: dict, out: str, board=None) -> dict:
    """One trial: train (or continue, or skip if done), evaluate, and return the result with its curves."""
    run_dir = Path(out) / "trials" / trial.name
    done = run_dir / "result.json"
    if done.exists():
        return json.loads(done.read_text())
    if settings["grid"] == "table2":
        result = _two_stage_trial(trial, settings, run_dir, board)
    else:
        result = _ppo_trial(trial, settings, run_dir, board)
    tmp = done.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result))
    os.replace(tmp, done)
    return result


def _ppo_trial(trial: Trial, settings: dict, run_dir: Path, board) -> dict:
    if (run_dir / "checkpoints" / "latest.pt").exists():
        args = ppo.Args(resume=str(run_dir), total_timesteps=settings["total_timesteps"])
    else:
        args = ppo.Args(
            env_id=trial.task,
            space=trial.variant,
            seed=trial.seed,
            runs_dir=str(run_dir.parent),
            exp_name=trial.name,
            total_timesteps=settings["total_timesteps"],
            num_envs=settings["num_envs"],
            sim_backend=settings["sim_backend"],
            eval_freq=settings["eval_freq"],
            num_eval_episodes=settings["eval_episodes"],
            **settings["tracking"],
            **({"num_steps": settings["num_steps"]} if settings["num_steps"] else {}),
        )
    ppo.train(args, on_update=_reporter(trial, board))
    agent, run_args = ppo.load_agent(run_dir / "checkpoints" / "latest.pt")
    return dict(
        trial=asdict(trial),
        evaluation=ppo.evaluate(run_args, agent, settings["eval_episodes"]),
        curves=_read_rows(run_dir / "progress.csv"),
    )


def _reporter(trial: Trial, board):
    """What sends a trial's update rows to the progress board (None without one)."""
    return None if board is None else (lambda row: board.report.remote(trial.name, row))


def _two_stage_trial(trial: Trial, settings: dict, run_dir: Path, board) -> dict:
    """Table 2's trial: every stage of the method (a trained stage is skipped, an interrupted one resumes), then
    the pipeline evaluated from the table; the curves are the stages' one after the other."""
    from asymdex_ms.grasp import two_stage

    config = str(Path(settings["two_stage_configs"]) / f"{trial.task}.json")
    train = two_stage.Train(
        config=config,
        method=trial.variant,
        total_timesteps=settings["total_timesteps"],
        num_envs=settings["num_envs"],
        seed=trial.seed,
        runs_dir=str(run_dir.parent),
        sim_backend=settings["sim_backend"],
        **settings["tracking"],
        **({"num_steps": settings["num_steps"]} if settings["num_steps"] else {}),
    )
    # into <out>/trials/<task>__<method>__<seed>: the trial's run dir
    two_stage.train(train, on_update=_reporter(trial, board))
    evaluation = two_stage.evaluate(
        two_stage.Evaluate(run=str(run_dir), episodes=settings["eval_episodes"], seed=trial.seed)
    )
    curves, offset = [], 0
    for stage in json.loads((run_dir / "stages.json").read_text())["stages"]:
        rows = _read_rows(run_dir / stage["name"] / "progress.csv")
        curves += [{**r, "global_step": str(offset + int(r["global_step"]))} for r in rows]
        offset += stage["trained_steps"]
    return dict(trial=asdict(trial), evaluation=evaluation, curves=curves)


def _read_rows(path: Path) -> list:
    with open(path, newline="") as f:
        return [dict(r) for r in csv.DictReader(f)]


class ProgressBoard:
    """A Ray actor that running trials report their updates to: the driver shows it without reading their files."""

    def __init__(self):
        self.latest = {}

    def report(self, name: str, row: dict):
        self.latest[name] = row

    def snapshot(self) -> dict:
        return dict(self.latest)


def _settings(args: Args) -> dict:
    return dict(
        grid=args.grid,
        two_stage_configs=str(Path(args.two_stage_configs).resolve()),
        total_timesteps=args.total_timesteps,
        num_envs=args.num_envs,
        num_steps=args.num_steps,
        sim_backend=args.sim_backend,
        eval_episodes=args.eval_episodes,
        eval_freq=args.eval_freq,
        tracking=dict(
            track=args.track, wandb_project=args.wandb_project, wandb_entity=args.wandb_entity, wandb_group=args.grid
        ),
    )


def with_config(args: Args, argv: list | None) -> Args:
    """The config file's settings, under the flags given on the command line."""
    if args.config is None:
        return args
    try:
        path = configs.resolve(args.config, configs.EXPERIMENTS)
    except FileNotFoundError as error:
        raise UserError(f"--config {error}") from None
    try:
        config = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise UserError(f"--config {path} is not valid JSON ({error})") from None
    unknown = sorted(set(config) - set(Args.__dataclass_fields__) - {"comment"})
    if unknown:
        raise UserError(f"--config {path}: unknown settings {unknown}; valid: {sorted(Args.__dataclass_fields__)}")
    given = {a.lstrip("-").split("=")[0].replace("-", "_") for a in (argv or []) if a.startswith("--")}
    merged = {k: v for k, v in config.items() if k != "comment" and k not in given}
    return Args(**{**asdict(args), **merged})


def check(args: Args) -> list:
    """The grid's trials, or a UserError naming the bad value, before Ray starts or anything is written."""
    tasks = grid_tasks(args.grid, args.two_stage_configs)
    chosen = tasks if args.tasks is None else args.tasks
    bad = [t for t in chosen if t not in tasks]
    if bad or not chosen:
        raise UserError(f"--tasks {bad or chosen} not in the {args.grid} grid; valid: {tasks}")
    if args.grid == "table2":
        from asymdex_ms.grasp import two_stage

        known = sorted(
            {m for t in chosen for m in two_stage.load_config(f"{args.two_stage_configs}/{t}.json")["methods"]}
        )
        bad = [m for m in args.methods if m not in known]
        if bad or not args.methods:
            raise UserError(f"--methods {bad or args.methods}: the configs have {known}")
    else:
        bad = [s for s in args.spaces if s not in SPACES]
        if bad or not args.spaces:
            raise UserError(f"--spaces {bad or args.spaces}: valid are {list(SPACES)}")
    for name in ("seeds", "total_timesteps", "num_envs", "eval_episodes"):
        if getattr(args, name) < 1:
            raise UserError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
    for name in ("eval_freq", "max_retries"):
        if getattr(args, name) < 0:
            raise UserError(f"--{name.replace('_', '-')} must be 0 or more, got {getattr(args, name)}")
    if args.track and importlib.util.find_spec("wandb") is None:
        raise UserError("--track logs to Weights & Biases, which is not installed: pip install wandb")
    cli.check_can_make_dir(Path(args.out))
    variants = args.methods if args.grid == "table2" else args.spaces
    return [Trial(t, v, seed) for t in chosen for v in variants for seed in range(1, args.seeds + 1)]


def run_grid(args: Args, trials: list) -> dict:
    """Run the trials on Ray, showing progress; trial name -> result (failed trials are left out)."""
    try:
        import ray
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy
    except ImportError:
        raise UserError("the grid runs on Ray, which is not installed: pip install 'asymdex_ms[experiments]'") from None

    if args.ray_address:
        ray.init(address=args.ray_address, log_to_driver=False)
    else:  # the trials are this machine's main job: Ray would run them at niceness 15, behind anything else
        os.environ.setdefault("RAY_worker_niceness", "0")
        ray.init(num_cpus=args.max_parallel or os.cpu_count(), include_dashboard=False, log_to_driver=False)
    gpus = args.gpus_per_trial if args.sim_backend == "gpu" else 0
    remote = ray.remote(num_cpus=args.num_envs, num_gpus=gpus, max_retries=args.max_retries)(run_trial)
    # the board lives on the driver's node: a lost worker node must not take the progress display with it
    here = NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=False)
    board = ray.remote(num_cpus=0, scheduling_strategy=here)(ProgressBoard).remote()
    out = str(Path(args.out).resolve())
    futures = {remote.remote(t, _settings(args), out, board): t for t in trials}
    results, failed = {}, {}
    try:
        while futures:
            ready, _ = ray.wait(list(futures), num_returns=1, timeout=10.0)
            for ref in ready:
                trial = futures.pop(ref)
                try:
                    results[trial.name] = ray.get(ref)
                except ray.exceptions.RayError as error:
                    failed[trial.name] = str(error).strip().splitlines()[-1]
            _show(trials, results, failed, _snapshot(ray, board))
    except KeyboardInterrupt:
        for ref in futures:
            ray.cancel(ref)
        print(f"\ninterrupted: {len(results)} trials done; rerun the same command to continue the others")
        raise
    finally:
        ray.shutdown()
    for name, why in failed.items():
        print(f"trial {name} failed: {why}")
    return results


def _snapshot(ray, board) -> dict:
    """The running trials' last reports, or none while the board cannot be reached (the trials go on without it)."""
    try:
        return ray.get(board.snapshot.remote(), timeout=10.0)
    except ray.exceptions.RayError:
        return {}


def _show(trials, results, failed, reports):
    running = [t.name for t in trials if t.name in reports and t.name not in results and t.name not in failed]
    pending = len(trials) - len(results) - len(failed) - len(running)
    line = f"[grid] done {len(results)} | failed {len(failed)} | running {len(running)} | pending {pending}"
    for name in running:
        row = reports[name]
        success = row.get("success_once")
        stage = f"stage {row['stage']}, " if "stage" in row else ""
        line += f"\n  {name}: {stage}{row['global_step']} steps, success {success if success != '' else '-'}"
    print(line, flush=True)


def write_table(grid: str, tasks: list, spaces: list, seeds: int, results: dict, out: Path) -> Path:
    """<grid>.md and <grid>.csv: rows tasks, columns spaces (or methods), the success rate's mean +- std over
    seeds (%), each row's best in bold (ties alike, none in a row that shows only zeros)."""
    names = [column_name(grid, s) for s in spaces]
    lines = ["| task | " + " | ".join(names) + " |", "|---" * (len(spaces) + 1) + "|"]
    rows, missing = [f"task,{'method' if grid == 'table2' else 'space'},mean,std,seeds,success_rates"], []
    for task in tasks:
        cells = {}
        for space in spaces:
            rates = []
            for seed in range(1, seeds + 1):
                result = results.get(Trial(task, space, seed).name)
                if result is None:
                    missing.append(Trial(task, space, seed).name)
                else:
                    rates.append(100 * result["evaluation"]["success_rate"])
            if rates:
                cells[space] = (float(np.mean(rates)), float(np.std(rates)), rates)
                mean, std = cells[space][:2]
                rows.append(f"{task},{space},{mean:.1f},{std:.1f},{len(rates)}," + ";".join(f"{r:.1f}" for r in rates))
        best = max((round(c[0], 1) for c in cells.values()), default=None)  # as shown: ties are ties in print
        text = []
        for space in spaces:
            if space not in cells:
                text.append("–")
                continue
            mean, std, rates = cells[space]
            cell = f"{mean:.1f} ± {std:.1f}" + ("" if len(rates) == seeds else f" ({len(rates)}/{seeds} seeds)")
            text.append(f"**{cell}**" if round(mean, 1) == best > 0 else cell)  # ties alike; a row of zeros: none
        lines.append(f"| {task} | " + " | ".join(text) + " |")
    (out / f"{grid}.md").write_text("\n".join(lines) + "\n")
    (out / f"{grid}.csv").write_text("\n".join(rows) + "\n")
    if missing:
        print(f"[grid] {len(missing)} trials missing from the table: {', '.join(missing)}")
    return out / f"{grid}.md"


def plot_curves(grid: str, task: str, spaces: list, seeds: int, results: dict, out: Path) -> Path | None:
    """<task>.png: rollout success and return vs env steps per space, mean +- std over seeds (Fig. 4's bands)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    drawn = False
    for space in spaces:
        runs = [results[n]["curves"] for n in (Trial(task, space, s).name for s in range(1, seeds + 1)) if n in results]
        if not runs:
            continue
        for ax, key in zip(axes, ("success_once", "return"), strict=True):
            series = [_series(rows, key) for rows in runs]
            series = [s for s in series if len(s[0])]
            if not series:
                continue
            end = min(x[-1] for x, _ in series)
            steps = np.linspace(min(x[0] for x, _ in series), end, 100)
            ys = np.stack([np.interp(steps, x, y) for x, y in series])
            mean, std = ys.mean(0), ys.std(0)
            (line,) = ax.plot(steps, mean, label=f"{column_name(grid, space)} ({len(series)} seeds)")
            ax.fill_between(steps, mean - std, mean + std, color=line.get_color(), alpha=0.2)
            drawn = True
    if not drawn:
        plt.close(fig)
        return None
    for ax, label in zip(axes, ("rollout success (success_once)", "episode return"), strict=True):
        ax.set_xlabel("env steps")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(task)
    fig.tight_layout()
    path = out / f"{task}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _series(rows: list, key: str) -> tuple:
    """(env steps, values) of the updates that logged ``key`` (updates with no finished episode log none)."""
    kept = [(float(r["global_step"]), float(r[key])) for r in rows if r.get(key) not in (None, "")]
    return (np.array([x for x, _ in kept]), np.array([y for _, y in kept])) if kept else (np.array([]), np.array([]))


def main(args: Args, argv: list | None = None) -> dict:
    args = with_config(args, argv)
    trials = check(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{args.grid}_command.json").write_text(json.dumps(asdict(args), indent=1))
    print(f"[grid] {args.grid}: {len(trials)} trials ({args.total_timesteps} env steps each) in {out}", flush=True)
    start = time.perf_counter()
    results = run_grid(args, trials)
    tasks = sorted({t.task for t in trials})
    variants = args.methods if args.grid == "table2" else args.spaces
    table = write_table(args.grid, tasks, variants, args.seeds, results, out)
    for task in tasks:
        plot_curves(args.grid, task, variants, args.seeds, results, out)
    print(table.read_text(), end="")
    print(f"[grid] wrote {table} and the curves in {time.perf_counter() - start:.0f} s")
    return results


def cli_main(argv=None):
    import sys

    argv = sys.argv[1:] if argv is None else argv
    return cli.run(
        lambda a: main(a, argv), Args, prog="python -m asymdex_ms.experiments", description=__doc__, argv=argv
    )


if __name__ == "__main__":
    cli_main()
