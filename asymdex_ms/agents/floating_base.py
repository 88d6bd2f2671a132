"""Pose control of a floating hand base without gimbal lock.

A floating base is three prismatic joints (world x, y, z) followed by FOUR revolute joints about the
local axes z, x, y, z, all through the base origin. Three revolute joints (Euler angles) lose a
rotational degree of freedom when the middle one reaches +-90 deg, so a base driven by them
cannot follow some small rotations (gimbal lock). With a fourth, redundant joint, the controller
solves the orientation by damped least squares and moves along the chain's null space towards
higher manipulability, which keeps it away from singular configurations: every orientation is
reachable and tracked smoothly. All functions are batched over environments and cheap (a few
dozen small tensor ops), since they run every control step.
"""

import torch

from asymdex_ms.geometry import se3
from asymdex_ms.kernels import Kernel

_EYE3 = torch.eye(3)


def wrist_frames(q_rot: torch.Tensor):
    """Base rotation (N, 3, 3) and angular Jacobian (N, 3, 4): the world axis of each joint.

    Rz(q0) Rx(q1) Ry(q2) Rz(q3) in closed form, column by column; the joint axes are columns of the partial
    products (z of the world, x after q0, y after q0 q1, z after q0 q1 q2)."""
    c, s = q_rot.cos().unsqueeze(-1).unbind(1), q_rot.sin().unsqueeze(-1).unbind(1)
    zero = torch.zeros_like(c[0])
    x0 = torch.cat([c[0], s[0], zero], -1)  # Rz(q0) x
    y1 = torch.cat([-s[0] * c[1], c[0] * c[1], s[1]], -1)  # Rz(q0) Rx(q1) y
    z1 = torch.cat([s[0] * s[1], -c[0] * s[1], c[1]], -1)  # Rz(q0) Rx(q1) z
    x2, z2 = c[2] * x0 - s[2] * z1, s[2] * x0 + c[2] * z1  # after Ry(q2)
    R = torch.stack([c[3] * x2 + s[3] * y1, c[3] * y1 - s[3] * x2, z2], -1)
    return R, torch.stack([torch.cat([zero, zero, torch.ones_like(zero)], -1), x0, y1, z2], -1)


def manipulability(J: torch.Tensor) -> torch.Tensor:
    """det(J J^T); 0 at a singularity."""
    return torch.linalg.det(J @ J.transpose(1, 2))


def _dot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (a * b).sum(-1)


def _cofactors(J: torch.Tensor) -> torch.Tensor:
    """(N, 4) signed 3x3 minors of the (N, 3, 4) Jacobian: they span its null space, and their squares sum to
    det(J J^T) (Cauchy-Binet), the manipulability."""
    a, b, c, d = J.unbind(-1)
    ab, cd = torch.linalg.cross(a, b), torch.linalg.cross(c, d)
    return torch.stack([_dot(b, cd), -_dot(a, cd), _dot(ab, d), -_dot(ab, c)], -1)


def _solve3(A: torch.Tensor, e: torch.Tensor) -> torch.Tensor:
    """A^-1 e for invertible (N, 3, 3) A and (N, 3) e, by the adjugate: with rows r_i, A^-1 = [r1 x r2, r2 x r0,
    r0 x r1] / det A."""
    r0, r1, r2 = A.unbind(1)
    adjugate = torch.stack([torch.linalg.cross(r1, r2), torch.linalg.cross(r2, r0), torch.linalg.cross(r0, r1)], -1)
    return se3.matmul(adjugate, e.unsqueeze(-1)).squeeze(-1) / _dot(r0, adjugate[:, :, 0]).unsqueeze(-1)


def solve_wrist(q_rot, target_q, iters: int = 1, damping: float = 0.05, gain: float = 0.3, max_null_step: float = 0.05):
    """Revolute joint targets (N, 4) near ``q_rot`` that turn the base towards orientation ``target_q``.

    One damped-least-squares step per iteration; called every control step from the measured joints,
    so the base converges on the target over a few steps (rate-limited actions keep errors small).
    The null-space step is capped (rad per call): joints moving fast in opposite directions would
    cancel only if the PD drives tracked them perfectly, so it is kept slow. The 3x3 algebra is in closed
    form (no LAPACK call, which costs ten small tensor ops).
    """
    target_R = se3.quaternion_to_matrix(target_q)
    damped = damping**2 * se3.on(_EYE3, q_rot)
    q = q_rot
    for _ in range(iters):
        R, J = wrist_frames(q)
        err = se3.rotation_vector(se3.matmul(target_R, R.transpose(1, 2)))
        JJT = se3.matmul(J, J.transpose(1, 2))
        dq = se3.matmul(J.transpose(1, 2), _solve3(JJT + damped, err).unsqueeze(-1)).squeeze(-1)
        # Null space of J (one direction: the cofactors), stepped up the manipulability gradient.
        cofactors = _cofactors(J)
        m = (cofactors**2).sum(-1)
        n = cofactors / m.sqrt().unsqueeze(-1).clamp_min(1e-6)
        h = 1e-3
        slope = ((_cofactors(wrist_frames(q + h * n)[1]) ** 2).sum(-1) - m) / h
        q = q + dq + (gain * slope).clamp(-max_null_step, max_null_step).unsqueeze(-1) * n
    return q


def initial_wrist(target_q: torch.Tensor) -> torch.Tensor:
    """Revolute joint values for an orientation, for resets: solved from the zero configuration."""
    q = torch.zeros(len(target_q), 4, dtype=target_q.dtype, device=target_q.device)
    return solve_wrist(q, target_q, iters=30, max_null_step=0.2)


def base_joint_targets(q_root: torch.Tensor, target_p: torch.Tensor, target_q: torch.Tensor):
    """Targets (N, 7) for the 3 prismatic + 4 revolute base joints to reach a world pose."""
    return torch.cat([target_p, solve_wrist(q_root[:, 3:], target_q)], dim=-1)


def _base_joint_targets_rows(q_root, target_p, target_q):
    return (base_joint_targets(q_root, target_p, target_q),)


compiled_base_joint_targets = Kernel(_base_joint_targets_rows, "base_joint_targets")
"""`base_joint_targets` compiled: a tuple of its one output."""
