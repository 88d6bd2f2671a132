"""The reference solutions' actions in every space: how often a space cannot express a step exactly, and whether the
converted actions still solve the task.

For each task, the solution (asymdex space) runs ``--episodes`` seeded episodes; each is then replayed in every space
from the same seed, each step's action converted from the replaying env's own state (``envs.convert``). Reported per
task and space: the share of steps a space could not express exactly (clipped, or facilitating fingers it holds),
and the success rate of the replays against the solution's.

    python baselines/convert_solutions.py --json-out docs/results/imitation/convert_solutions.json
"""

from dataclasses import dataclass, field

import gymnasium as gym
import torch
from provenance import rows_per_task, solved_env_ids

import asymdex_ms  # noqa: F401  (registers the envs)
from asymdex_ms import cli
from asymdex_ms.envs.convert import convert
from asymdex_ms.envs.spaces import SPACES
from asymdex_ms.solutions import SOLUTIONS


@dataclass
class Args:
    env_ids: list = field(default_factory=list)
    """the tasks (default: every task with a reference solution)"""
    episodes: int = 10
    """seeds 0, 1, ..."""
    json_out: str | None = None


def _episode(env, seed: int, act) -> tuple:
    """(success, steps, inexact steps) of one episode from ``seed`` driven by ``act(env) -> (action, exact)``."""
    env.reset(seed=seed)
    success, steps, inexact = False, 0, 0
    while True:
        action, exact = act(env)
        *_, terminated, truncated, info = env.step(action)
        success, steps, inexact = success or bool(info["success"].any()), steps + 1, inexact + int(not exact)
        if bool((terminated | truncated).any()):
            return success, steps, inexact


def measure(env_id: str, episodes: int) -> dict:
    make = lambda space: gym.make(env_id, num_envs=1, sim_backend="cpu", space=space, render_backend="none")  # noqa: E731
    env = make("asymdex")
    solution, recorded = SOLUTIONS[env_id](env), []

    def solve(e):
        action = solution.act(e)
        recorded[-1].append(action)
        return action, True

    results = {}
    for seed in range(episodes):
        recorded.append([])
        env.reset(seed=seed)
        solution.reset(env)
        results.setdefault("solution", []).append(_episode(env, seed, solve)[0])
    env.close()
    row = dict(env_id=env_id, episodes=episodes, solution_success=sum(results["solution"]) / episodes, spaces={})
    for space in SPACES:
        env, outcomes = make(space), []
        for seed, actions in enumerate(recorded):
            steps = iter(actions)

            def replay(e, steps=steps, actions=actions, space=space):
                action = next(steps, None)
                if action is None:  # the replay runs longer than the solution did: hold still
                    action = torch.zeros(1, actions[0].shape[-1])
                converted, exact = convert(e.unwrapped, action, "asymdex", space)
                return converted, bool(exact[0])

            outcomes.append(_episode(env, seed, replay))
        env.close()
        total = sum(o[1] for o in outcomes)
        row["spaces"][space] = dict(
            replay_success=sum(o[0] for o in outcomes) / episodes, inexact_share=sum(o[2] for o in outcomes) / total
        )
    return row


def main(args: Args) -> list:
    env_ids = solved_env_ids(args.env_ids)
    if args.episodes < 1:
        raise cli.UserError(f"--episodes must be at least 1, got {args.episodes}")
    if args.json_out:
        cli.check_writable(args.json_out)
    run = lambda env_id: measure(env_id, args.episodes)  # noqa: E731
    return rows_per_task(env_ids, run, args.json_out, "python baselines/convert_solutions.py", args)


if __name__ == "__main__":
    cli.run(main, Args, prog="python baselines/convert_solutions.py", description=__doc__)
