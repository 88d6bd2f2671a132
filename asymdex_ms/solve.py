"""Run a task's reference solution: ``python -m asymdex_ms.solve --env-id BottleCap-v1 --episodes 20``.

The scripted, privileged controllers in ``asymdex_ms/solutions`` act batched over an env's ``num_envs``, so the
episodes run in batches of ``--num-envs`` envs (asymdex space, default alpha and randomization): one env on the CPU
sim (the default), many on ManiSkill's GPU sim (``--sim-backend gpu --num-envs 1024``), which is how
demonstrations are made in bulk. Env i of batch k is reset with seed ``--seed + k * num_envs + i`` (all envs of a
batch together, ``env.reset(seed=[...])``), so episode j has seed ``--seed + j`` whatever the batch size; each
episode's line names its seed. The batch steps until every env's episode has ended (terminated, as a success does,
or truncated); an env that ended keeps stepping with the others, but its result is its first end's (success or
not, and the step), and its first success's step is kept too. The last batch counts only the envs it needs. The
last lines are the demos (successful episodes) made per minute of solving (from the first reset to the last step,
not counting the env's build) and the success rate.
On the CPU sim PhysX keeps contact state across a reset (the env's state is the same, the first step differs when
objects start in contact; ManiSkill's RotateSingleObjectInHand does the same): an episode can end differently when
run alone (``--seed 5 --episodes 1``) than after others. A rate is reproduced by the same ``--seed``,
``--episodes``, ``--num-envs`` and sim.
With ``--record-dir`` the successful episodes are written as ManiSkill trajectories (``RecordEpisode``: .h5 and
.json, env states and actions, each env's episode up to its first end, flushed as it ends: a batch's in the order
they end, each episode's ``trajectory`` in the returned results), which ManiSkill's replay tool replays and
converts once our envs are registered
(``python -m asymdex_ms.run mani_skill.trajectory.replay_trajectory --traj-path DIR/<env id>.h5 ...``). ManiSkill
seeds the torch generator from which the tasks draw a batch's initial states with the batch's first seed, so with
more than one env an episode's start depends on its batch, and its trajectory replays from its recorded first state
(``--use-first-env-state`` or ``--use-env-states``), not from its seed alone. ``--render-video`` also writes an
mp4 per saved episode (with several envs, one per batch, the envs tiled).
"""

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import gymnasium as gym
import numpy as np
import torch

import asymdex_ms  # noqa: F401  (registers the envs)
from asymdex_ms import cli
from asymdex_ms.solutions import SOLUTIONS

SIM_BACKENDS = ("cpu", "gpu")  # ppo.py's names (less its "auto"); gym.make's are "cpu" and "physx_cuda"


@dataclass
class Args:
    env_id: str = "BottleCap-v1"
    """a task with a reference solution (listed above)"""
    episodes: int = 10
    """how many episodes to run"""
    seed: int = 0
    """episode j (env i of batch k, j = k * num_envs + i) is reset with seed + j"""
    num_envs: int = 1
    """envs run together, in batches (more than 1 needs the GPU sim)"""
    sim_backend: Literal["cpu", "gpu"] = "cpu"
    """cpu: one env; gpu: ManiSkill's GPU sim (needs CUDA)"""
    record_dir: Path | None = None
    """write the episodes as ManiSkill trajectory files here (successful ones only, unless --save-failed)"""
    save_failed: bool = False
    """also record the episodes that fail"""
    render_video: bool = False
    """also write an mp4 per recorded episode (needs --record-dir)"""


def check_args(args: Args) -> None:
    """A UserError for the first bad value, before anything is built or written."""
    if args.env_id not in SOLUTIONS:
        raise cli.UserError(f"no reference solution for {args.env_id!r}; solved tasks: {sorted(SOLUTIONS)}")
    if args.episodes < 1:
        raise cli.UserError(f"--episodes must be at least 1, got {args.episodes}")
    if args.num_envs < 1:
        raise cli.UserError(f"--num-envs must be at least 1, got {args.num_envs}")
    if args.sim_backend not in SIM_BACKENDS:
        raise cli.UserError(f"--sim-backend must be one of {list(SIM_BACKENDS)}, got {args.sim_backend!r}")
    if args.sim_backend == "gpu" and not torch.cuda.is_available():
        raise cli.UserError("--sim-backend gpu needs CUDA, and torch finds no CUDA device here: use --sim-backend cpu")
    if args.sim_backend == "cpu" and args.num_envs > 1:
        raise cli.UserError(f"the CPU sim runs one env: --num-envs {args.num_envs} needs --sim-backend gpu")
    if args.render_video and args.record_dir is None:
        raise cli.UserError("--render-video writes into --record-dir: give one")
    if args.record_dir is not None:
        cli.check_can_make_dir(args.record_dir)


def batch_sizes(episodes: int, num_envs: int) -> list:
    """How many envs each batch counts: ``num_envs``, the last batch what is left (10 episodes, 4 envs: 4, 4, 2)."""
    return [min(num_envs, episodes - start) for start in range(0, episodes, num_envs)]


def batch_seeds(seed: int, batch: int, num_envs: int) -> list:
    """The episode seeds of a batch's envs: env i of batch k gets ``seed + k * num_envs + i``."""
    return [seed + batch * num_envs + i for i in range(num_envs)]


@dataclass
class Outcomes:
    """A batch's results so far, one entry per env (numpy arrays; -1: not yet). An env's result is its first end's:
    the step it ended (``end_step``), whether it succeeded then (``success``), and the step of its first success up
    to then (``success_step``); what it does after is not counted."""

    end_step: np.ndarray
    success: np.ndarray
    success_step: np.ndarray

    @classmethod
    def start(cls, num_envs: int) -> "Outcomes":
        return cls(np.full(num_envs, -1), np.zeros(num_envs, dtype=bool), np.full(num_envs, -1))

    @property
    def ended(self) -> np.ndarray:
        return self.end_step >= 0


def note_step(outcomes: Outcomes, done, success, elapsed_steps):
    """The outcomes after one step (``done``: terminated or truncated, ``success``, ``elapsed_steps``: per env),
    and the mask of the envs whose episode ended first at this step."""
    done, success, elapsed_steps = (np.asarray(x).reshape(-1) for x in (done, success, elapsed_steps))
    running = ~outcomes.ended
    first_end = running & done
    first_success = running & success & (outcomes.success_step < 0)
    return (
        Outcomes(
            end_step=np.where(first_end, elapsed_steps, outcomes.end_step),
            success=np.where(first_end, success, outcomes.success),
            success_step=np.where(first_success, elapsed_steps, outcomes.success_step),
        ),
        first_end,
    )


def _numpy(x) -> np.ndarray:
    return x.cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def main(args: Args) -> dict:
    check_args(args)
    num_envs = args.num_envs
    env = gym.make(
        args.env_id,
        num_envs=num_envs,
        space="asymdex",
        sim_backend="physx_cuda" if args.sim_backend == "gpu" else "cpu",
        obs_mode="state",
        render_mode="rgb_array" if args.render_video else None,
        render_backend="gpu" if args.render_video else "none",
    )
    recording = args.record_dir is not None
    if recording:
        from mani_skill.utils.gym_utils import find_max_episode_steps_value
        from mani_skill.utils.wrappers.record import RecordEpisode

        Path(args.record_dir).mkdir(parents=True, exist_ok=True)
        env = RecordEpisode(
            env,
            str(args.record_dir),
            trajectory_name=args.env_id,
            save_video=args.render_video,
            save_on_reset=False,
            # several envs: a tiled video per batch, flushed at its end (a batch is at most an episode long)
            max_steps_per_video=find_max_episode_steps_value(env) + 1 if args.render_video and num_envs > 1 else None,
            source_type="scripted",
            source_desc=f"asymdex_ms.solutions ({args.env_id})",
        )
    solution = SOLUTIONS[args.env_id](env)
    results, saved = [], 0
    started = time.perf_counter()
    for k, counted in enumerate(batch_sizes(args.episodes, num_envs)):
        seeds = batch_seeds(args.seed, k, num_envs)
        env.reset(seed=seeds if num_envs > 1 else seeds[0])  # one env: one seed, as the recorded reset_kwargs were
        solution.reset(env)
        outcomes, trajectories = Outcomes.start(num_envs), [None] * num_envs
        while not outcomes.ended.all():
            _, _, terminated, truncated, info = env.step(solution.act(env))
            outcomes, ended = note_step(
                outcomes, _numpy(terminated | truncated), _numpy(info["success"]), _numpy(info["elapsed_steps"])
            )
            if recording:  # each env's episode up to its first end; the envs a last batch does not count: unsaved
                for i in np.flatnonzero(ended):
                    save = bool(i < counted and (outcomes.success[i] or args.save_failed))
                    env.flush_trajectory(env_idxs_to_flush=[i], save=save)
                    trajectories[i] = f"traj_{saved}" if save else None  # RecordEpisode numbers the saved ones
                    saved += save
        if recording:
            env.flush_trajectory(save=False)  # drop the steps after the first ends: the next batch starts clean
            if args.render_video:
                env.flush_video(save=any(t is not None for t in trajectories))
        for i in range(counted):
            success, steps = bool(outcomes.success[i]), int(outcomes.end_step[i])
            results.append(
                dict(
                    seed=seeds[i],
                    success=success,
                    steps=steps,
                    first_success_step=int(outcomes.success_step[i]) if outcomes.success_step[i] >= 0 else None,
                    trajectory=trajectories[i],
                )
            )
            print(
                f"episode {len(results) - 1} (seed {seeds[i]}): {'success' if success else 'failure'} after "
                f"{steps} steps",
                flush=True,
            )
    seconds = time.perf_counter() - started
    env.close()
    steps_to_success = [r["steps"] for r in results if r["success"]]
    wins = len(steps_to_success)
    demos_per_minute = 60 * wins / seconds
    if wins:
        print(f"mean steps to success {np.mean(steps_to_success):.1f}")
    print(f"demos per minute {demos_per_minute:.1f} ({wins} in {seconds:.1f} s, {num_envs} envs, {args.sim_backend})")
    print(f"success rate {wins / args.episodes:.2f} ({wins}/{args.episodes})")
    return dict(
        env_id=args.env_id,
        episodes=args.episodes,
        successes=wins,
        steps_to_success=steps_to_success,
        seeds=[r["seed"] for r in results],
        results=results,
        num_envs=num_envs,
        sim_backend=args.sim_backend,
        seconds=seconds,
        demos_per_minute=demos_per_minute,
        saved=saved,
    )


def cli_main(argv=None):
    description = f"{__doc__}\nTasks with a solution: {', '.join(sorted(SOLUTIONS))}"
    return cli.run(main, Args, prog="python -m asymdex_ms.solve", description=description, argv=argv)


if __name__ == "__main__":
    cli_main()
