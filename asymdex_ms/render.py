"""Off-screen video export: ``python -m asymdex_ms.render --env-id BlockInCup-v1 --out clip.mp4``.

Renders the env's human render camera (SAPIEN off-screen; on a CPU-only machine through Mesa's
lavapipe Vulkan driver) while it is stepped, and writes an mp4 with imageio/ffmpeg. Actions are
uniform random, scaled by ``--action-scale`` (0: zero actions, the hands hold still), or a policy's:
``--checkpoint`` (a PPO or imitation checkpoint) acts deterministically, in its own space and env kwargs, until
the episode ends or ``--steps`` pass.
"""

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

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
    out: Path | None = None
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
    checkpoint: Path | None = None
    """a checkpoint whose policy acts (its env id must be --env-id's; its space and env kwargs are used)"""


def record(args: Args) -> dict:
    """Step the env, render each step, write the video; returns a summary of what was written."""
    cli.check_asymdex_env_id(args.env_id)
    if args.steps < 0 or args.fps < 1:
        raise cli.UserError(f"--steps must be 0 or more and --fps at least 1, got {args.steps} and {args.fps}")
    out = args.out or Path("videos") / f"{args.env_id}.mp4"
    kwargs, agent = dict(space=args.space), None
    if args.checkpoint is not None:
        from asymdex_ms import ppo

        agent, run_args = ppo.load_agent(args.checkpoint)
        if run_args.env_id != args.env_id:
            raise cli.UserError(f"--checkpoint {args.checkpoint} is a policy of {run_args.env_id}, not {args.env_id}")
        kwargs = ppo.make_env_kwargs(run_args)
    cli.check_writable(out)  # before rendering, not after
    env = gym.make(args.env_id, num_envs=1, render_mode="rgb_array", sim_backend="cpu", **kwargs)
    obs, _ = env.reset(seed=args.seed)
    generator = torch.Generator().manual_seed(args.seed)
    frames, info = [env.render()[0].cpu().numpy()], {}
    for _ in range(args.steps):
        if agent is None:
            action = (torch.rand(env.action_space.shape, generator=generator) * 2 - 1) * args.action_scale
        else:
            with torch.no_grad():
                action = agent.act(torch.as_tensor(obs, dtype=torch.float32).view(1, -1), deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        frames.append(env.render()[0].cpu().numpy())
        if agent is not None and bool((terminated | truncated).any()):
            break
    env.close()
    imageio.mimwrite(out, frames, fps=args.fps, macro_block_size=1)
    frames = np.stack(frames)
    success = bool(info["success"].any()) if "success" in info else None
    return dict(
        path=str(out), frames=len(frames), shape=frames.shape[1:], pixel_std=float(frames.std()), success=success
    )


def main(args: Args):
    summary = record(args)
    ended = "" if summary["success"] is None else f", success {summary['success']}"
    print(f"wrote {summary['path']}: {summary['frames']} frames of {summary['shape']}{ended}")


def cli_main(argv=None):
    return cli.run(
        main, Args, prog="python -m asymdex_ms.render", description=f"{__doc__}\n{cli.env_ids_help()}", argv=argv
    )


if __name__ == "__main__":
    cli_main()
