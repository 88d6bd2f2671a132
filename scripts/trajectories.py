"""Seeded trajectories of every task, to check that a refactor changes no behaviour.

    python scripts/trajectories.py --out /tmp/before.json       # before the change
    python scripts/trajectories.py --compare /tmp/before.json   # after it: exit 1 and name what differs

Each AsymDex env, in every space, is reset with seeds 0 and 1 and stepped with seeded uniform random actions
(one CPU env, on the eager control path: the compiled one agrees with it to float32 rounding, not to the bit).
Tasks with a tabletop start are also run from the table: in the grasp phase (``phase="grasp"``), handed over to
the interaction phase after 20 steps, and in the interaction phase from the start. Per step, the
observation, reward, success and failure are recorded; the file holds a SHA-256 of each trajectory's values and
the machine it was recorded on, and the comparison asks for equality to the last bit (CPU PhysX in one process is
deterministic; another CPU, or other versions of torch, SAPIEN or ManiSkill, can round differently).
``tests/data/trajectories.json`` is the reference ``tests/test_trajectories.py`` compares with on such a machine.
"""

import argparse
import hashlib
import json
import os
import sys
from pathlib import Path

import gymnasium as gym
import torch
from mani_skill.utils.registration import REGISTERED_ENVS

import asymdex_ms  # noqa: F401  (registers the envs)
from asymdex_ms.envs.registry import asymdex_env_ids

SPACES = ("sym", "asym", "rel", "asymdex")


def rollout(env, seed: int, steps: int, hand_over_at: int = None) -> list:
    g = torch.Generator().manual_seed(seed)
    obs, _ = env.reset(seed=seed)
    rows = [obs[0].tolist()]
    for t in range(steps):
        if t == hand_over_at:
            env.unwrapped.hand_over()
        action = torch.rand(env.unwrapped.action_space.shape, generator=g) * 2 - 1
        obs, reward, terminated, truncated, info = env.step(action)
        rows.append(obs[0].tolist() + [float(reward[0]), float(info["success"][0]), float(info["fail"][0])])
    return rows


def record(steps: int = 30, seeds=(0, 1)) -> dict:
    runs = {}
    for env_id in asymdex_env_ids():
        runs_of = {space: dict(space=space) for space in SPACES}
        if REGISTERED_ENVS[env_id].cls.table_starts:
            runs_of["table grasp"] = dict(start="table", phase="grasp")
            runs_of["table interact"] = dict(start="table")
        for name, kwargs in runs_of.items():
            env = gym.make(env_id, num_envs=1, sim_backend="cpu", compiled=False, **kwargs)
            hand_over_at = 20 if kwargs.get("phase") == "grasp" else None
            for seed in seeds:
                runs[f"{env_id} {name} seed {seed}"] = rollout(env, seed, steps, hand_over_at)
            env.close()
    return runs


def machine() -> dict:
    """What a recording's bits depend on besides the code: the CPU, the cores torch uses, the versions."""
    import mani_skill
    import sapien

    cpu = next(
        (
            line.split(":", 1)[1].strip()
            for line in Path("/proc/cpuinfo").read_text().splitlines()
            if line.startswith("model name")
        ),
        "?",
    )
    versions = dict(torch=torch.__version__, sapien=sapien.__version__, mani_skill=mani_skill.__version__)
    return dict(cpu=cpu, cores=os.cpu_count(), torch_threads=torch.get_num_threads(), **versions)


def digests(runs: dict) -> dict:
    """A SHA-256 per trajectory of its values' exact decimal forms."""
    return {key: hashlib.sha256(json.dumps(rows).encode()).hexdigest() for key, rows in runs.items()}


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python scripts/trajectories.py", description=__doc__.splitlines()[0])
    parser.add_argument("--out", help="write the trajectories to this JSON file")
    parser.add_argument("--compare", help="compare with a file written by --out")
    parser.add_argument("--steps", type=int, default=30)
    args = parser.parse_args(argv)
    if bool(args.out) == bool(args.compare):
        parser.error("give one of --out or --compare")
    if args.compare:
        try:
            before = json.loads(Path(args.compare).read_text())
        except (OSError, ValueError) as e:
            parser.error(f"cannot read {args.compare}: {e}")
    runs = digests(record(args.steps))
    if args.out:
        Path(args.out).write_text(json.dumps(dict(machine=machine(), steps=args.steps, trajectories=runs), indent=1))
        print(f"wrote {len(runs)} trajectories to {args.out}")
        return 0
    if before["machine"] != machine():
        print(f"note: recorded on {before['machine']}, this is {machine()}: bits may differ for that reason alone")
    before = before["trajectories"]
    differ = sorted(k for k in set(before) | set(runs) if before.get(k) != runs.get(k))
    for key in differ:
        print(f"differs: {key}")
    print(f"{len(runs) - len(differ)} of {len(runs)} trajectories are the same")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
