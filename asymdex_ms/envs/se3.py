"""Batched SE(3)/SO(3) helpers on torch tensors (quaternions are wxyz, as in SAPIEN/ManiSkill).

Poses are passed as (p, q) pairs of shape (N, 3) and (N, 4). The log/exp maps give a proper
difference of two poses (no Euler-angle subtraction) and let a displacement be scaled (``power``).
"""
import torch

from mani_skill.utils.geometry.rotation_conversions import (
    axis_angle_to_quaternion,
    quaternion_apply,
    quaternion_invert,
    quaternion_multiply,
    quaternion_to_axis_angle,
)


def skew(w: torch.Tensor) -> torch.Tensor:
    """(N, 3) -> (N, 3, 3) cross-product matrices."""
    z = torch.zeros_like(w[:, 0])
    return torch.stack(
        [z, -w[:, 2], w[:, 1], w[:, 2], z, -w[:, 0], -w[:, 1], w[:, 0], z], dim=-1
    ).view(-1, 3, 3)


def _left_jacobian(w: torch.Tensor) -> torch.Tensor:
    """SO(3) left Jacobian V(w), which maps a twist's linear part to the translation of exp(twist)."""
    theta = w.norm(dim=-1, keepdim=True).unsqueeze(-1)
    small = theta < 1e-6
    t = torch.where(small, torch.ones_like(theta), theta)
    a = torch.where(small, 0.5 - theta**2 / 24, (1 - torch.cos(t)) / t**2)
    b = torch.where(small, 1.0 / 6 - theta**2 / 120, (t - torch.sin(t)) / t**3)
    W = skew(w)
    eye = torch.eye(3, device=w.device, dtype=w.dtype).expand_as(W)
    return eye + a * W + b * (W @ W)


def pose_mul(p1, q1, p2, q2):
    """Compose T1 * T2."""
    return p1 + quaternion_apply(q1, p2), quaternion_multiply(q1, q2)


def pose_inv(p, q):
    qi = quaternion_invert(q)
    return -quaternion_apply(qi, p), qi


def axis_angle(q: torch.Tensor) -> torch.Tensor:
    """Quaternion -> rotation vector of the shortest rotation (angle in [0, pi])."""
    return quaternion_to_axis_angle(torch.where(q[..., :1] < 0, -q, q))


def log(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """SE(3) log: pose -> twist (v, w) of shape (N, 6) with exp(twist) == pose."""
    w = axis_angle(q)
    v = torch.linalg.solve(_left_jacobian(w), p.unsqueeze(-1)).squeeze(-1)
    return torch.cat([v, w], dim=-1)


def exp(twist: torch.Tensor):
    """SE(3) exp: twist (N, 6) -> pose (p, q)."""
    v, w = twist[:, :3], twist[:, 3:]
    p = (_left_jacobian(w) @ v.unsqueeze(-1)).squeeze(-1)
    return p, axis_angle_to_quaternion(w)


def power(p, q, c):
    """The displacement T**c (c a float or (N, 1) tensor): the same screw motion, scaled by c."""
    return exp(c * log(p, q))


def rotation_error(q_target: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """World-frame rotation vector that rotates ``q`` onto ``q_target``."""
    return axis_angle(quaternion_multiply(q_target, quaternion_invert(q)))
