"""Pre-grasp annotations (PGDM): where a hand starts relative to an object it must grasp from the table.

One file per task, ``annotations/<task module>.json``: role -> {object_in_base, fingers, close[, turn_sign]}.

- ``object_in_base``: the object's pose (p, q wxyz) in the hand base frame at the pre-grasp;
- ``fingers``: hand joint -> position at the pre-grasp (joints not named are open);
- ``close``: actuated joint -> target, a scripted closing (``close_and_lift``). The learned grasp does not
  use it; it checks that the annotation and the physics allow a grasp that survives the lift;
- ``turn_sign`` (optional, +1 or -1): which way the lift turns the hand about its fingers' axis when the turn
  to the interaction start is close to half a turn (a hand rolled from palm down to palm up); without it, the
  shorter way. One way can hold an object that the other drops.

``python -m asymdex_ms.grasp.show --env-id BlockInCup-v1`` renders an image per annotation.
"""

import json
from dataclasses import dataclass
from pathlib import Path

import torch

from asymdex_ms.grasp import acquisition

ANNOTATION_DIR = Path(__file__).parent / "annotations"


@dataclass(frozen=True)
class PreGrasp:
    object_in_base: list
    fingers: dict
    close: dict
    turn_sign: int = 0


def annotation_file(name: str) -> Path:
    return ANNOTATION_DIR / f"{name}.json"


def load_pregrasps(name: str) -> dict:
    """role -> PreGrasp for a task (``name``: its module name); {} if it has no annotations."""
    path = annotation_file(name)
    if not path.exists():
        return {}
    return {role: PreGrasp(**a) for role, a in json.loads(path.read_text()).items()}


def close_and_lift(env, on_step=None) -> torch.Tensor:
    """Run a grasp-phase episode with the annotations' scripted closing instead of a policy: every grasping
    hand's finger targets move from the pre-grasp to ``close`` over ``CLOSE_STEPS`` while the script lifts the
    base. ``env``: a (wrapped) env with start="table", phase="grasp", already reset. Returns the firm-grasp
    test at the end, (N, len(grasp_roles)); ``on_step(step)`` is called after every step."""
    u = env.unwrapped
    grasping, start, closed = u.acquisition, {}, {}
    for role in grasping.grasp_roles:
        agent, annotation = getattr(u, role), grasping.pregrasps[role]
        names = agent.action_joint_names
        start[role] = torch.tensor([annotation.fingers.get(j, 0.0) for j in names], device=u.device)
        closed[role] = torch.tensor([annotation.close.get(j, 0.0) for j in names], device=u.device)
    for step in range(acquisition.GRASP_STEPS):
        share = min(1.0, (step + 1) / acquisition.CLOSE_STEPS)
        targets = {r: (start[r] + share * (closed[r] - start[r])).expand(u.num_envs, -1) for r in grasping.grasp_roles}
        env.step(grasping.grasp_action(targets))
        if on_step:
            on_step(step)
    return grasping.grasp_firm()
