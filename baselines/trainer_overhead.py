"""Trainer overhead: env steps/s while training vs the same envs stepped alone, in one run.

    python baselines/trainer_overhead.py --env-id BlockInCup-v1 --num-envs 2 --steps 4096

Both halves use the trainer's own ``Envs`` (CPU worker processes here, the GPU sim on a GPU), the
same number of envs and the same number of env steps. The ratio is training / alone (goal >= 0.8).
"""
import csv
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import torch
import tyro

from asymdex_ms import ppo
from asymdex_ms.vec_env import Envs


@dataclass
class Args:
    env_id: str = "BlockInCup-v1"
    space: str = "asymdex"
    num_envs: int = 2
    num_steps: int = 64
    steps: int = 4096
    """env steps for each half"""
    sim_backend: str = "cpu"


def main(args: Args) -> dict:
    train_args = ppo.Args(
        env_id=args.env_id, space=args.space, num_envs=args.num_envs, num_steps=args.num_steps,
        total_timesteps=args.steps, sim_backend=args.sim_backend, checkpoint_freq=10**9,
    )  # fmt: skip
    run_args = ppo.resolved(train_args)
    num_envs = run_args.num_envs
    envs = Envs(args.env_id, ppo.make_env_kwargs(run_args), num_envs, run_args.sim_backend == "gpu")
    envs.reset(seed=0)
    start = time.perf_counter()
    for _ in range(args.steps // num_envs):
        envs.step(torch.rand(num_envs, envs.act_dim, device=envs.device) * 2 - 1)
    alone = args.steps / (time.perf_counter() - start)
    envs.close()
    with tempfile.TemporaryDirectory() as tmp:
        train_args.runs_dir = tmp
        run = ppo.train(train_args)
        rows = list(csv.DictReader(open(Path(run) / "progress.csv")))
        per_update = [float(r["steps_per_s"]) for r in rows]
    training = len(per_update) / sum(1.0 / s for s in per_update)  # steps/s over all updates
    result = dict(env_alone_steps_per_s=alone, training_steps_per_s=training, ratio=training / alone)
    print(f"env alone {alone:.1f} steps/s, training {training:.1f} steps/s, ratio {training / alone:.2f}")
    return result


if __name__ == "__main__":
    main(tyro.cli(Args))
