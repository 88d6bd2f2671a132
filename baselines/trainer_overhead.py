"""Trainer overhead and scaling: env steps/s while training vs the same envs stepped alone, and training with
``--num-envs`` envs vs with one, in one run.

    python baselines/trainer_overhead.py --env-id BlockInCup-v1 --num-envs 2 --steps 4096

Every part uses the trainer's own ``Envs`` (CPU worker processes here, the GPU sim on a GPU) and the same number
of env steps. ``ratio`` is training / alone at ``--num-envs`` (goal >= 0.8); ``scaling`` is training at
``--num-envs`` / training with one env and otherwise the same run (goal >= 1.4 for 2 envs on 2 cores).
``in_run_ratio`` is training / the env steps/s of the training run's own ``Envs.step`` calls: the share of the
training time the envs step, free of what differs between two runs' episodes (the policy's actions are not the
random ones, and a TwistLid-v1 env's speed varies by 20% from run to run on this machine).
"""

import csv
import dataclasses
import json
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
    """env steps for each part"""
    sim_backend: str = "cpu"
    json_out: str | None = None
    """also write the figures as JSON to this file"""


def stepped_alone(train_args: ppo.Args, steps: int) -> float:
    """Env steps/s of the trainer's envs under random actions, with no learner."""
    run_args = ppo.resolved(train_args)
    envs = Envs(train_args.env_id, ppo.make_env_kwargs(run_args), run_args.num_envs, run_args.sim_backend == "gpu")
    envs.reset(seed=0)
    start = time.perf_counter()
    for _ in range(steps // run_args.num_envs):
        envs.step(torch.rand(run_args.num_envs, envs.act_dim, device=envs.device) * 2 - 1)
    elapsed = time.perf_counter() - start
    envs.close()
    return steps / elapsed


def training(train_args: ppo.Args) -> tuple:
    """Env steps/s of a training run, over all its updates (from its progress.csv), and those of its envs: its env
    steps over the time spent in ``Envs.step``."""
    stepping = [0.0, 0]  # seconds, env steps
    step = Envs.step

    def timed_step(envs, action):
        start = time.perf_counter()
        result = step(envs, action)
        if envs.device.type == "cuda":
            torch.cuda.synchronize()  # the GPU sim's step returns before its kernels finish
        stepping[0] += time.perf_counter() - start
        stepping[1] += envs.num_envs
        return result

    Envs.step = timed_step
    try:
        with tempfile.TemporaryDirectory() as tmp:
            run = ppo.train(dataclasses.replace(train_args, runs_dir=tmp))
            per_update = [
                float(r["steps_per_s"]) for r in csv.DictReader((Path(run) / "progress.csv").read_text().splitlines())
            ]
    finally:
        Envs.step = step
    return len(per_update) / sum(1.0 / s for s in per_update), stepping[1] / stepping[0]


def main(args: Args) -> dict:
    train_args = ppo.Args(
        env_id=args.env_id,
        space=args.space,
        num_envs=args.num_envs,
        num_steps=args.num_steps,
        total_timesteps=args.steps,
        sim_backend=args.sim_backend,
        checkpoint_freq=10**9,
    )
    alone = stepped_alone(train_args, args.steps)
    trained, in_run = training(train_args)
    one_env, _ = training(dataclasses.replace(train_args, num_envs=1, num_steps=args.num_steps * args.num_envs))
    result = dict(
        env_id=args.env_id,
        num_envs=args.num_envs,
        env_alone_steps_per_s=alone,
        training_steps_per_s=trained,
        ratio=trained / alone,
        env_steps_per_s_in_training=in_run,
        in_run_ratio=trained / in_run,
        one_env_training_steps_per_s=one_env,
        scaling=trained / one_env,
    )
    print(
        f"{args.num_envs} envs alone {alone:.1f} steps/s, training {trained:.1f} (ratio {trained / alone:.2f}; its "
        f"envs {in_run:.1f}, in-run ratio {trained / in_run:.2f}); 1 env training {one_env:.1f} (scaling "
        f"{trained / one_env:.2f})"
    )
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main(tyro.cli(Args))
