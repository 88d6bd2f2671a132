"""Run a task's reference solution: ``python -m asymdex_ms.solve --env-id BottleCap-v1 --episodes 20``.

Episode i is reset with seed ``--seed + i`` (asymdex space, default alpha and randomization, one CPU env) and
driven by the scripted, privileged controller in ``asymdex_ms/solutions``. The last line is the success rate.
The episodes run one after another in one env, and on the CPU sim PhysX keeps contact state across a reset (the
env's state is the same, the first step differs when objects start in contact; ManiSkill's
RotateSingleObjectInHand does the same): an episode can end differently when run alone (``--seed 5 --episodes 1``)
than after others. A rate is reproduced by the same ``--seed`` and ``--episodes``.
With ``--record-dir`` the successful episodes are written as ManiSkill trajectories (``RecordEpisode``: .h5 and
.json, env states and actions), which ManiSkill's replay tool replays and converts once our envs are registered
(``python -m asymdex_ms.run mani_skill.trajectory.replay_trajectory --traj-path DIR/<env id>.h5 ...``);
``--render-video`` also writes an mp4 per saved episode.
"""

from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import gymnasium as gym
import numpy as np

import asymdex_ms  # noqa: F401  (registers the envs)
from asymdex_ms import cli
from asymdex_ms.solutions import SOLUTIONS


@dataclass
class Args:
    env_id: str = "BottleCap-v1"
    """a task with a reference solution (listed above)"""
    episodes: int = 10
    """how many episodes to run"""
    seed: int = 0
    """episode i is reset with seed + i"""
    record_dir: Optional[Path] = None
    """write the episodes as ManiSkill trajectory files here (successful ones only, unless --save-failed)"""
    save_failed: bool = False
    """also record the episodes that fail"""
    render_video: bool = False
    """also write an mp4 per recorded episode (needs --record-dir)"""


def main(args: Args) -> dict:
    if args.env_id not in SOLUTIONS:
        raise cli.UserError(f"no reference solution for {args.env_id!r}; solved tasks: {sorted(SOLUTIONS)}")
    if args.episodes < 1:
        raise cli.UserError(f"--episodes must be at least 1, got {args.episodes}")
    if args.render_video and args.record_dir is None:
        raise cli.UserError("--render-video writes into --record-dir: give one")
    if args.record_dir is not None:
        cli.check_can_make_dir(args.record_dir)
    env = gym.make(
        args.env_id,
        num_envs=1,
        space="asymdex",
        sim_backend="cpu",
        obs_mode="state",
        render_mode="rgb_array" if args.render_video else None,
    )
    if args.record_dir is not None:
        from mani_skill.utils.wrappers.record import RecordEpisode

        Path(args.record_dir).mkdir(parents=True, exist_ok=True)
        env = RecordEpisode(
            env,
            str(args.record_dir),
            trajectory_name=args.env_id,
            save_video=args.render_video,
            save_on_reset=False,
            source_type="scripted",
            source_desc=f"asymdex_ms.solutions ({args.env_id})",
        )
    solution = SOLUTIONS[args.env_id](env)
    steps_to_success = []
    for i in range(args.episodes):
        env.reset(seed=args.seed + i)
        solution.reset(env)
        while True:
            _, _, terminated, truncated, info = env.step(solution.act(env))
            if (terminated | truncated).any():
                break
        success, steps = bool(info["success"][0]), int(info["elapsed_steps"][0])
        if success:
            steps_to_success.append(steps)
        if args.record_dir is not None:
            env.flush_trajectory(save=success or args.save_failed)
            if args.render_video:
                env.flush_video(save=success or args.save_failed)
        print(
            f"episode {i} (seed {args.seed + i}): {'success' if success else 'failure'} after {steps} steps", flush=True
        )
    env.close()
    wins = len(steps_to_success)
    if wins:
        print(f"mean steps to success {np.mean(steps_to_success):.1f}")
    print(f"success rate {wins / args.episodes:.2f} ({wins}/{args.episodes})")
    return dict(env_id=args.env_id, episodes=args.episodes, successes=wins, steps_to_success=steps_to_success)


def cli_main(argv=None):
    description = f"{__doc__}\nTasks with a solution: {', '.join(sorted(SOLUTIONS))}"
    return cli.run(main, Args, prog="python -m asymdex_ms.solve", description=description, argv=argv)


if __name__ == "__main__":
    cli_main()
