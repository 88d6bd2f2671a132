"""Off-screen video export: ``python -m asymdex_ms.render --env-id BlockInCup-v1 --out clip.mp4``.

Renders the env's human render camera (SAPIEN off-screen; on a CPU-only machine through Mesa's
lavapipe Vulkan driver) while it is stepped, and writes an mp4 with imageio/ffmpeg. Actions are
uniform random, scaled by ``--action-scale`` (0: zero actions, the hands hold still).
"""
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import imageio
import numpy as np
import torch
import tyro

import asymdex_ms  # noqa: F401  (registers the envs)


@dataclass
class Args:
    env_id: str = "BlockInCup-v1"
    out: Path = Path("videos/BlockInCup-v1.mp4")
    space: str = "asymdex"
    steps: int = 90
    """control steps to record (60 per simulated second)"""
    seed: int = 0
    action_scale: float = 0.3
    """random actions uniform in [-scale, scale]; 0 steps the env with zero actions"""
    fps: int = 30


def record(args: Args) -> dict:
    """Step the env, render each step, write the video; returns a summary of what was written."""
    env = gym.make(args.env_id, num_envs=1, space=args.space, render_mode="rgb_array", sim_backend="cpu")
    env.reset(seed=args.seed)
    generator = torch.Generator().manual_seed(args.seed)
    frames = [env.render()[0].cpu().numpy()]
    for _ in range(args.steps):
        action = (torch.rand(env.action_space.shape, generator=generator) * 2 - 1) * args.action_scale
        env.step(action)
        frames.append(env.render()[0].cpu().numpy())
    env.close()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    imageio.mimwrite(args.out, frames, fps=args.fps, macro_block_size=1)
    frames = np.stack(frames)
    return dict(path=str(args.out), frames=len(frames), shape=frames.shape[1:], pixel_std=float(frames.std()))


if __name__ == "__main__":
    summary = record(tyro.cli(Args))
    print(f"wrote {summary['path']}: {summary['frames']} frames of {summary['shape']}")
