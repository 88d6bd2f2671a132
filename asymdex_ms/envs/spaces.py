"""The paper's four observation/action spaces (Sec. 4.1-4.2, Appendix C, Table 3).

=========  ==============  ==========================================================
space      paper name      idea
=========  ==============  ==========================================================
sym        Sym             both hands, absolute (world) poses, both hands' fingers acted
asym       Asym-w/o-rel    facilitating fingers hold their grasp: only its base is acted
rel        Rel-w/o-asym    both hands' fingers, one relative base action (Eq. 1)
asymdex    AsymDex         dominant fingers + one relative base action, poses in P_f
=========  ==============  ==========================================================

A space is two ordered lists of named components. The env computes every component's value;
the space picks and orders them, so the flat ``state`` observation is the concatenation of the
``state_dict`` entries in the order listed here.
"""

from collections.abc import Callable
from dataclasses import dataclass

import torch

# Observation components (all computed by BimanualEnv.observation_components).
#   <role>_qpos / <role>_qvel: the hand's finger+wrist joints (not the floating base joints)
#   <role>_base: world pose (p, q wxyz) of the hand base xi^b
#   <role>_object: world pose of the object held/manipulated by that role
#   dominant_base_in_P_f, dominant_object_in_P_f: the relative poses xi^b_r, xi^obj_r
#   facilitating_object_in_facilitating_base: the held object in its own hand's base frame
#   prev_action: the action of the previous step (zeros after reset)
# Action components:
#   <role>_fingers: change of the actuated finger joint targets, scaled to [-1, 1]
#   <role>_base: change of the base pose target in the world (3 position + 3 rotation vector)
#   relative_base: change of the dominant base's pose relative to P_f, split by Eq. 1
POSE = 7
BASE_ACTION = 6
ROLES = ("dominant", "facilitating")  # the two hands' roles; component names start with them


@dataclass(frozen=True)
class Component:
    """One observed quantity: how it is computed (a zero-argument function of the sim state, (N, size)), its
    size, and the observation noise it gets (``randomization.NOISE_KINDS``; None: never noised)."""

    observe: Callable[[], torch.Tensor]
    size: int
    noise: str | None


@dataclass(frozen=True)
class Space:
    name: str
    paper_name: str
    observation: tuple
    action: tuple


SPACES = {
    s.name: s
    for s in [
        Space(
            "sym",
            "Sym",
            observation=(
                "dominant_qpos",
                "dominant_qvel",
                "dominant_base",
                "facilitating_qpos",
                "facilitating_qvel",
                "facilitating_base",
                "dominant_object",
                "facilitating_object",
            ),
            action=("dominant_fingers", "dominant_base", "facilitating_fingers", "facilitating_base"),
        ),
        Space(
            "asym",
            "Asym-w/o-rel",
            observation=(
                "dominant_qpos",
                "dominant_qvel",
                "dominant_base",
                "facilitating_base",
                "dominant_object",
                "facilitating_object",
            ),
            action=("dominant_fingers", "dominant_base", "facilitating_base"),
        ),
        Space(
            "rel",
            "Rel-w/o-asym",
            observation=(
                "dominant_qpos",
                "dominant_qvel",
                "facilitating_qpos",
                "facilitating_qvel",
                "dominant_base_in_P_f",
                "dominant_object_in_P_f",
                "facilitating_object_in_facilitating_base",
            ),
            action=("dominant_fingers", "facilitating_fingers", "relative_base"),
        ),
        Space(
            "asymdex",
            "AsymDex",
            observation=("dominant_qpos", "dominant_qvel", "dominant_base_in_P_f", "dominant_object_in_P_f"),
            action=("dominant_fingers", "relative_base"),
        ),
    ]
}


def get_space(name: str) -> Space:
    if name not in SPACES:
        raise ValueError(f"Unknown space {name!r}; valid spaces are {sorted(SPACES)}")
    return SPACES[name]


def action_sizes(space: Space, n_dominant_fingers: int, n_facilitating_fingers: int) -> dict:
    """Ordered {component: size} of a space's flat action for hands with these actuated joints."""
    sizes = dict(
        dominant_fingers=n_dominant_fingers,
        facilitating_fingers=n_facilitating_fingers,
        dominant_base=BASE_ACTION,
        facilitating_base=BASE_ACTION,
        relative_base=BASE_ACTION,
    )
    return {name: sizes[name] for name in space.action}


def split_action(action, sizes: dict) -> dict:
    """Flat (N, D) action -> {component: (N, size)} in the order of ``sizes``."""
    out, start = {}, 0
    for name, size in sizes.items():
        out[name] = action[:, start : start + size]
        start += size
    return out
