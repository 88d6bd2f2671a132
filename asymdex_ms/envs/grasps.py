"""The grasps that hold each task's objects when an episode starts, and how they are made.

A task gives a ``GraspSeed`` for each role that holds its object at reset: where its object is put against the
open hand and the finger targets that close the hand. ``synthesize`` simulates the closing (object weightless, so it is
not dropped before the fingers meet it), lets gravity act, and stores the settled state: hand
joint positions, finger targets and the object's pose in the hand base frame. Resets start from
that state, so a grasp is in contact equilibrium from the first step and holds by friction alone.

Stored next to the task files: ``tasks/grasps/<task module>.json`` (``<task module>_allegro.json`` for an arm
task with ``facilitating_hand="allegro"``). Regenerate with
``python -m asymdex_ms.envs.grasps --env-id BlockInCup-v1`` after changing a hand or an object.
"""

import json
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

GRASP_DIR = Path(__file__).parent / "tasks" / "grasps"

# Closing targets of a Shadow-hand power grasp (rad); joints not named stay at 0.
POWER_GRASP = dict(
    FFJ2=1.3,
    FFJ1=1.2,
    MFJ2=1.3,
    MFJ1=1.2,
    RFJ2=1.3,
    RFJ1=1.2,
    LFJ4=0.3,
    LFJ2=1.3,
    LFJ1=1.2,
    THJ4=1.0,
    THJ3=1.1,
    THJ2=0.1,
    THJ1=0.4,
    THJ0=-0.6,
)


@dataclass
class GraspSeed:
    object_in_base: list  # p (3) + q (4, wxyz) of the object in the hand base frame
    close: dict  # actuated joint -> closing target


@dataclass
class Grasp:
    hand_qpos: dict  # hand joint -> position
    finger_targets: dict  # actuated joint -> PD target (past contact, so the fingers squeeze)
    object_in_base: list


def grasp_file(name: str) -> Path:
    return GRASP_DIR / f"{name}.json"


def from_seed(seed: GraspSeed, open_qpos: dict) -> Grasp:
    """The seed as a grasp of the open hand (``open_qpos``: hand joint -> position)."""
    return Grasp(dict(open_qpos), dict(seed.close), list(seed.object_in_base))


_making = False  # True while ``synthesize`` builds the env whose grasps it is about to make


@contextmanager
def _making_grasps():
    global _making
    _making, before = True, _making
    try:
        yield
    finally:
        _making = before


def load_grasps(name: str, seeds: dict, open_qpos: dict, command: str) -> dict:
    """role -> Grasp from the stored file. Without the file the objects would start in open hands and fall, so
    that is an error naming ``command``, the one that makes it; only ``synthesize`` starts from the raw seeds."""
    path = grasp_file(name)
    if path.exists():
        return {role: Grasp(**g) for role, g in json.loads(path.read_text()).items()}
    if not _making:
        raise FileNotFoundError(f"no stored start grasps at {path}: make them with `{command}`")
    return {role: from_seed(seed, open_qpos[role]) for role, seed in seeds.items()}


def synthesize(
    env_id: str = "BlockInCup-v1", facilitating_hand: str | None = None, close_s: float = 0.75, settle_s: float = 0.5
) -> Path:
    """Close each hand on its object from the task's seeds and store the settled grasps
    (``facilitating_hand``: for the arm tasks, which hand's grasps; default: the task's default)."""
    import gymnasium as gym

    import asymdex_ms  # noqa: F401  (registers the envs)
    from asymdex_ms.envs.relative_control import relative_pose

    hand = {} if facilitating_hand is None else dict(facilitating_hand=facilitating_hand)
    no_randomization = dict(observation_noise=False, action_noise=False, randomize_friction=False)
    with _making_grasps():
        env = gym.make(env_id, space="sym", num_envs=1, sim_backend="cpu", **hand, **no_randomization)
    env.reset(seed=0)
    u = env.unwrapped
    for role in u.hand_starts:  # grasps are made with the hands at their nominal poses
        with torch.device(u.device):
            root, p, q = getattr(u, role).root_qpos_for_start(u.hand_starts[role].nominal())
        u.place_base(role, torch.arange(u.num_envs), root, p, q)
    seeds = {role: from_seed(seed, getattr(u, role).open_hand_qpos()) for role, seed in u.grasp_seeds.items()}
    u.start_in_grasps(seeds)
    objs = {role: getattr(u, f"{role}_object") for role in seeds}
    closed = {role: u._finger_target[role].clone() for role in seeds}
    zero = torch.zeros(env.action_space.shape)
    for body in u.object_bodies():
        body.disable_gravity = True
    steps = int(close_s * u.control_freq)
    for i in range(steps):  # close gradually, so the fingers meet the object without knocking it away
        for role in seeds:
            u._finger_target[role] = closed[role] * (i + 1) / steps
        env.step(zero)
    for body in u.object_bodies():
        body.disable_gravity = False
    for _ in range(int(settle_s * u.control_freq)):
        env.step(zero)
    grasps = {}
    for role, obj in objs.items():
        agent = getattr(u, role)
        base = agent.base_link.pose
        rel = torch.cat(relative_pose(base.p, base.q, obj.pose.p, obj.pose.q), dim=-1)[0]
        qpos = dict(zip(agent.hand_joint_names, agent.hand_qpos()[0].tolist(), strict=True))
        targets = dict(zip(agent.action_joint_names, closed[role][0].tolist(), strict=True))  # within the joint limits
        grasps[role] = asdict(Grasp(qpos, targets, rel.tolist()))
    path = grasp_file(u.grasp_name)
    env.close()
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(grasps, indent=1))
    return path


if __name__ == "__main__":
    from asymdex_ms import cli
    from asymdex_ms.envs import grasps  # the module the envs read ``_making`` from: under -m this file is another copy

    cli.run(
        lambda path: print("wrote", path),
        grasps.synthesize,
        prog="python -m asymdex_ms.envs.grasps",
        description=synthesize.__doc__,
    )
