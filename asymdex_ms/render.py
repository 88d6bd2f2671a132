"""Off-screen video export: ``python -m asymdex_ms.render --env-id BlockInCup-v1 --out clip.mp4``.

Renders the env's human render camera (SAPIEN off-screen; on a CPU-only machine through Mesa's
lavapipe Vulkan driver) while it is stepped, and writes an mp4 with imageio/ffmpeg. Actions are
uniform random, scaled by ``--action-scale`` (0: zero actions, the hands hold still).
"""

from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional

import gymnasium as gym
import imageio
import numpy as np
import torch

import asymdex_ms  # noqa: F401  (registers the envs)
from asymdex_ms import cli


@dataclass
class Args:
    env_id: str = "BlockInCup-v1"
    """an AsymDex env id (listed above)"""
    out: Optional[Path] = None
    """the mp4 to write; default videos/<env-id>.mp4"""
    space: Literal["sym", "asym", "rel", "asymdex"] = "asymdex"
    """the space the random actions are drawn in"""
    steps: int = 90
    """control steps to record (60 per simulated second)"""
    seed: int = 0
    """the episode's seed and the random actions' seed"""
    action_scale: float = 0.3
    """random actions uniform in [-scale, scale]; 0 steps the env with zero actions"""
    fps: int = 30
    """frames per second of the video"""


def record(args: Args) -> dict:
    """Step the env, render each step, write the video; returns a summary of what was written."""
    if args.env_id not in cli.asymdex_env_ids():
        raise cli.UserError(f"unknown env id {args.env_id!r}; valid: {cli.asymdex_env_ids()}")
    if args.steps < 0 or args.fps < 1:
        raise cli.UserError(f"--steps must be 0 or more and --fps at least 1, got {args.steps} and {args.fps}")
    out = args.out or Path("videos") / f"{args.env_id}.mp4"
    cli.check_writable(out)  # before rendering, not after
    env = gym.make(args.env_id, num_envs=1, space=args.space, render_mode="rgb_array", sim_backend="cpu")
    env.reset(seed=args.seed)
    generator = torch.Generator().manual_seed(args.seed)
    frames = [env.render()[0].cpu().numpy()]
    for _ in range(args.steps):
        action = (torch.rand(env.action_space.shape, generator=generator) * 2 - 1) * args.action_scale
        env.step(action)
        frames.append(env.render()[0].cpu().numpy())
    env.close()
    imageio.mimwrite(out, frames, fps=args.fps, macro_block_size=1)
    frames = np.stack(frames)
    return dict(path=str(out), frames=len(frames), shape=frames.shape[1:], pixel_std=float(frames.std()))


def main(args: Args):
    summary = record(args)
    print(f"wrote {summary['path']}: {summary['frames']} frames of {summary['shape']}")


def cli_main(argv=None):
    return cli.run(
        main, Args, prog="python -m asymdex_ms.render", description=f"{__doc__}\n{cli.env_ids_help()}", argv=argv
    )


if __name__ == "__main__":
    cli_main()
