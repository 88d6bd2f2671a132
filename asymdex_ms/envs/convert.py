"""A step's action in one space as the action of another: the same change of the finger and base targets.

An action changes persistent targets (``BimanualEnv._step_action``): each hand's finger targets by
``finger_action_scale`` rad per unit, and each hand's base target by a world displacement, either given
directly (the ``<role>_base`` components of sym and asym: a move of ``base_position_scale`` m and a turn of
``base_rotation_scale`` rad per unit) or split between the two bases by Eq. 1 (``relative_base``). ``commands``
reads what an action does from the env's current state; ``as_action`` writes that as another space's action.

What a space cannot express is clipped and reported: a world base action is at most one unit a step, while
Eq. 1's screw motion of a base about P_f can move it further (a turn of the frame carries the base round it), and
spaces without the facilitating fingers (asym, asymdex) hold them, so a command that moves them has no
equivalent there. A space with a relative base action takes only a relative command (a pair of world motions is
in general not one of Eq. 1's splits).
"""

import torch

from asymdex_ms.envs import spaces
from asymdex_ms.envs.spaces import ROLES
from asymdex_ms.geometry import se3


class NotExpressible(ValueError):
    """The action of one space has no counterpart in another."""


def _reference(u, role: str) -> tuple:
    """What a base command moves (the ``base_targets`` kwarg): the previous target or the base's pose."""
    return u.base_pose(role) if u.base_targets == "pose" else u._base_target[role]


def commands(u, action: torch.Tensor, space: str) -> dict:
    """What ``action`` (N, D) of ``space`` does from ``u``'s current state (an unwrapped env in its interaction phase,
    of any space): ``<role>_fingers`` (N, k) finger actions, absent for a role whose fingers hold; ``<role>_base``
    the world displacement (dp (N, 3), dq (N, 4)) of its base target, p -> p + dp, q -> dq q; ``relative_base``
    the relative command when it came from one."""
    source = spaces.get_space(space)
    sizes = spaces.action_sizes(source, len(u.dominant.action_joint_names), len(u.facilitating.action_joint_names))
    parts = spaces.split_action(action.clamp(-1.0, 1.0), sizes)
    out = {name: parts[name] for name in parts if name.endswith("_fingers")}
    for role in ROLES:
        if f"{role}_base" in parts:
            a = parts[f"{role}_base"]
            out[f"{role}_base"] = (
                u.base_position_scale * a[:, :3],
                se3.axis_angle_to_quaternion(u.base_rotation_scale * a[:, 3:]),
            )
    if "relative_base" in parts:
        out["relative_base"] = parts["relative_base"]
        for role, (t, q) in zip(ROLES, u.relative_displacements(parts["relative_base"]), strict=True):
            p = _reference(u, role)[0]  # W maps p to t + R p: a move of t + R p - p
            out[f"{role}_base"] = (t + se3.quaternion_apply(q, p) - p, q)
    return out


def as_action(u, made: dict, space: str) -> tuple:
    """The action (N, D) of ``space`` that does what ``commands`` read, and whether it does so exactly (N,): False
    where a part had to be clipped to [-1, 1] or facilitating fingers that ``space`` holds were moved."""
    target = spaces.get_space(space)
    sizes = spaces.action_sizes(target, len(u.dominant.action_joint_names), len(u.facilitating.action_joint_names))
    n = u.num_envs
    exact = torch.ones(n, dtype=torch.bool, device=u.device)
    parts = []
    for name, size in sizes.items():
        if name == "relative_base":
            if "relative_base" not in made:
                raise NotExpressible(
                    f"space {space!r} acts by a relative command, and world base actions are not one of Eq. 1's splits"
                )
            part = made["relative_base"]
        elif name.endswith("_fingers"):
            part = made.get(name, torch.zeros(n, size, device=u.device))
        else:
            dp, dq = made[name]
            part = torch.cat([dp / u.base_position_scale, se3.rotation_vector(se3.quaternion_to_matrix(dq))], -1)
            part[:, 3:] /= u.base_rotation_scale
        exact &= (part.abs() <= 1.0 + 1e-5).all(-1)
        parts.append(part.clamp(-1.0, 1.0))
    for role in ROLES:
        if f"{role}_fingers" in made and f"{role}_fingers" not in sizes:
            exact &= (made[f"{role}_fingers"] == 0).all(-1)
    return torch.cat(parts, -1), exact


def convert(u, action: torch.Tensor, source: str, target: str) -> tuple:
    """``action`` of space ``source`` as the action of space ``target`` from ``u``'s current state: (action,
    exact), see ``as_action``."""
    if source == target:
        return action.clamp(-1.0, 1.0), torch.ones(len(action), dtype=torch.bool, device=action.device)
    return as_action(u, commands(u, action, source), target)
