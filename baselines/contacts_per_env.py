"""How many contacts one env of each task makes: what the GPU sim's contact buffers must hold per env.

PhysX's GPU sim keeps every env's contact points and patches in buffers sized once, at ``gpu_init``
(``GPUMemoryConfig.max_rigid_contact_count`` / ``max_rigid_patch_count``); a step that makes more overflows
them. The CPU sim reports the same narrow-phase contacts (``scene.px.get_contacts()``), so one CPU env shows
what an env needs: this script steps each task through its reference solution (the hands closing on and moving
the objects) and then random actions, and records the most contact pairs and contact points of any step.

    python baselines/contacts_per_env.py --json-out docs/results/gpu/contacts_per_env.json   # every task
"""

from dataclasses import dataclass, field

import gymnasium as gym
import torch
from provenance import rows_per_task, solved_env_ids

import asymdex_ms  # noqa: F401  (registers the envs)
from asymdex_ms import cli
from asymdex_ms.solutions import SOLUTIONS


@dataclass
class Args:
    env_ids: list = field(default_factory=list)
    """the tasks (default: every task with a reference solution)"""
    episodes: int = 3
    """solution episodes per task (seeds 0, 1, ...)"""
    random_steps: int = 200
    """random-action steps per task after the solution episodes"""
    json_out: str | None = None


def _count(scene) -> tuple:
    """(contact pairs, contact points) of the last physics step."""
    contacts = scene.px.get_contacts()
    return len(contacts), sum(len(c.points) for c in contacts)


def measure(env_id: str, episodes: int, random_steps: int) -> dict:
    env = gym.make(env_id, num_envs=1, sim_backend="cpu", obs_mode="state", render_backend="none")
    u = env.unwrapped
    most = dict(pairs=0, points=0)
    step_scene = u.scene.step

    def counted_step():  # every physics substep, not only the last of a control step
        step_scene()
        pairs, points = _count(u.scene)
        most["pairs"], most["points"] = max(most["pairs"], pairs), max(most["points"], points)

    u.scene.step = counted_step
    solution = SOLUTIONS[env_id](env)
    for seed in range(episodes):
        env.reset(seed=seed)
        solution.reset(env)
        done = False
        while not done:
            *_, terminated, truncated, _ = env.step(solution.act(env))
            done = bool((terminated | truncated).any())
    env.reset(seed=episodes)
    generator = torch.Generator().manual_seed(0)
    for _ in range(random_steps):
        *_, terminated, truncated, _ = env.step(torch.rand(env.action_space.shape, generator=generator) * 2 - 1)
        if (terminated | truncated).any():
            env.reset()
    env.close()
    return dict(env_id=env_id, max_contact_pairs=most["pairs"], max_contact_points=most["points"])


def main(args: Args) -> list:
    env_ids = solved_env_ids(args.env_ids)
    if args.json_out:
        cli.check_writable(args.json_out)
    run = lambda env_id: measure(env_id, args.episodes, args.random_steps)  # noqa: E731
    return rows_per_task(env_ids, run, args.json_out, "python baselines/contacts_per_env.py", args)


if __name__ == "__main__":
    cli.run(main, Args, prog="python baselines/contacts_per_env.py", description=__doc__)
