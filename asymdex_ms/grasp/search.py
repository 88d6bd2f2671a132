"""Search for a pre-grasp annotation: ``python -m asymdex_ms.grasp.search --env-id BottleCap-v1 --role facilitating``.

A random search around the task's annotation (or a seed file of your own, ``--start``). Each candidate moves the
object's place in the hand by up to ``--position`` in each axis and each pre-grasp joint and closing target by up
to ``--joints`` (within the joint limits). It then runs the scripted closing and lift (``pregrasp.close_and_lift``)
on ``--seeds`` episodes. Candidates rank by the number of firm grasps, then by the lowest lift of the object. The
best is written to ``--out``: copy it into ``annotations/<task>.json`` and look at it with ``asymdex_ms.grasp.show``.
Candidate 0 is the starting annotation itself, so the search never returns anything worse.
"""

import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Literal

import gymnasium as gym
import numpy as np

import asymdex_ms  # noqa: F401  (registers the envs)
from asymdex_ms import cli
from asymdex_ms.grasp.pregrasp import PreGrasp, close_and_lift


@dataclass
class Args:
    env_id: str = "BottleCap-v1"
    """a task with a tabletop start: BlockInCup-v1 or BottleCap-v1"""
    role: Literal["dominant", "facilitating"] = "facilitating"
    """the hand whose pre-grasp is searched"""
    start: Path | None = None
    """a JSON file with one annotation to start from (default: the task's)"""
    candidates: int = 50
    """candidates tried, the first being the starting annotation"""
    seeds: int = 2
    """episodes per candidate"""
    position: float = 0.01
    """m: largest change of the object's place in the hand, per axis"""
    joints: float = 0.3
    """rad: largest change of a pre-grasp joint or closing target"""
    search_seed: int = 0
    """seed of the random perturbations"""
    out: Path = Path("pregrasp_search.json")
    """where the best candidate is written"""


def _perturb(annotation: PreGrasp, rng, position: float, joints: float, limits: dict) -> PreGrasp:
    def jitter(values: dict) -> dict:
        moved = {j: v + rng.uniform(-joints, joints) for j, v in values.items()}
        return {j: round(float(np.clip(v, *limits[j])) if j in limits else v, 3) for j, v in moved.items()}

    offset = [round(v + rng.uniform(-position, position), 4) for v in annotation.object_in_base[:3]]
    return replace(
        annotation,
        object_in_base=offset + list(annotation.object_in_base[3:]),
        fingers=jitter(annotation.fingers),
        close=jitter(annotation.close),
    )


def score(env, role: str, annotation: PreGrasp, seeds: int) -> tuple:
    """(firm grasps, lowest lift of the object in m) of the scripted closing over ``seeds`` episodes."""
    u = env.unwrapped
    u.acquisition.set_pregrasp(role, annotation)
    firm, lifts = 0, []
    for seed in range(seeds):
        # a rebuilt scene: PhysX keeps contact state across a plain reset, and a score would depend on the
        # candidates scored before it (a candidate firm in a fresh env can then score 0)
        env.reset(seed=seed, options=dict(reconfigure=True))
        obj = getattr(u, f"{role}_object")
        rest = obj.pose.p[0, 2].item()
        firm += bool(close_and_lift(env).all())
        lifts.append(obj.pose.p[0, 2].item() - rest)
    return firm, min(lifts)


def search(args: Args) -> dict:
    if args.candidates < 1 or args.seeds < 1:
        raise cli.UserError(f"--candidates and --seeds must be at least 1, got {args.candidates} and {args.seeds}")
    if args.start is not None and not args.start.is_file():
        raise cli.UserError(f"--start {args.start}: no such file")
    cli.check_writable(args.out)
    env = gym.make(args.env_id, start="table", phase="grasp", grasp_roles=args.role, num_envs=1, sim_backend="cpu")
    u = env.unwrapped
    start = PreGrasp(**json.loads(args.start.read_text())) if args.start else u.acquisition.pregrasps[args.role]
    agent = getattr(u, args.role)
    limits = dict(zip(agent.robot.active_joints_map, agent.robot.get_qlimits()[0].tolist(), strict=True))
    rng = np.random.default_rng(args.search_seed)
    best = None
    for i in range(args.candidates):
        candidate = start if i == 0 else _perturb(start, rng, args.position, args.joints, limits)
        result = score(env, args.role, candidate, args.seeds)
        print(f"candidate {i}: {result[0]}/{args.seeds} firm, lowest lift {result[1]:.3f} m", flush=True)
        if best is None or result > best[0]:
            best = (result, candidate)
    env.close()
    (firm, lift), annotation = best
    out = dict(annotation=asdict(annotation), firm=firm, seeds=args.seeds, lowest_lift=lift)
    args.out.write_text(json.dumps(out, indent=1))
    print(f"best: {firm}/{args.seeds} firm, lowest lift {lift:.3f} m; written to {args.out}")
    return out


def cli_main(argv=None):
    return cli.run(search, Args, prog="python -m asymdex_ms.grasp.search", description=__doc__, argv=argv)


if __name__ == "__main__":
    cli_main()
