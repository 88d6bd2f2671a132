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

from asymdex_ms.envs import se3

_COFACTOR_SIGNS = torch.tensor([1.0, -1.0, 1.0, -1.0])


def _rotations(q_rot: torch.Tensor) -> torch.Tensor:
    """(N, 4) joint angles -> (N, 4, 3, 3) rotations about the joints' local axes z, x, y, z."""
    c, s = q_rot.cos(), q_rot.sin()
    o, i = torch.zeros_like(c[:, 0]), torch.ones_like(c[:, 0])
    rz = lambda k: [c[:, k], -s[:, k], o, s[:, k], c[:, k], o, o, o, i]  # noqa: E731
    rx = [i, o, o, o, c[:, 1], -s[:, 1], o, s[:, 1], c[:, 1]]
    ry = [c[:, 2], o, s[:, 2], o, i, o, -s[:, 2], o, c[:, 2]]
    return torch.stack([torch.stack(m, -1) for m in (rz(0), rx, ry, rz(3))], 1).view(-1, 4, 3, 3)


def wrist_frames(q_rot: torch.Tensor):
    """Base rotation (N, 3, 3) and angular Jacobian (N, 3, 4): the world axis of each joint."""
    r = _rotations(q_rot)
    r12 = r[:, 0] @ r[:, 1]
    r123 = r12 @ r[:, 2]
    axes = torch.stack([r[:, 0, :, 2], r[:, 0, :, 0], r12[:, :, 1], r123[:, :, 2]], -1)
    return r123 @ r[:, 3], axes


def manipulability(J: torch.Tensor) -> torch.Tensor:
    """det(J J^T); 0 at a singularity."""
    return torch.linalg.det(J @ J.transpose(1, 2))


def solve_wrist(q_rot, target_q, iters: int = 1, damping: float = 0.05, gain: float = 0.3, max_null_step: float = 0.05):
    """Revolute joint targets (N, 4) near ``q_rot`` that turn the base towards orientation ``target_q``.

    One damped-least-squares step per iteration; called every control step from the measured joints,
    so the base converges on the target over a few steps (rate-limited actions keep errors small).
    The null-space step is capped (rad per call): joints moving fast in opposite directions would
    cancel only if the PD drives tracked them perfectly, so it is kept slow.
    """
    target_R = se3.quaternion_to_matrix(target_q)
    eye3 = torch.eye(3, dtype=q_rot.dtype, device=q_rot.device)
    q = q_rot
    for _ in range(iters):
        R, J = wrist_frames(q)
        err = se3.rotation_vector(target_R @ R.transpose(1, 2))
        JJt = J @ J.transpose(1, 2)
        dq = (J.transpose(1, 2) @ torch.linalg.solve(JJt + damping**2 * eye3, err.unsqueeze(-1))).squeeze(-1)
        # Null space of J (one direction: the cofactors), stepped up the manipulability gradient.
        minors = torch.stack([J[:, :, [1, 2, 3]], J[:, :, [0, 2, 3]], J[:, :, [0, 1, 3]], J[:, :, [0, 1, 2]]], 1)
        n = torch.linalg.det(minors) * _COFACTOR_SIGNS.to(q)
        n = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        h = 1e-3
        slope = (manipulability(wrist_frames(q + h * n)[1]) - manipulability(J)) / h
        q = q + dq + (gain * slope).clamp(-max_null_step, max_null_step).unsqueeze(-1) * n
    return q


def initial_wrist(target_q: torch.Tensor) -> torch.Tensor:
    """Revolute joint values for an orientation, for resets: solved from the zero configuration."""
    q = torch.zeros(len(target_q), 4, dtype=target_q.dtype, device=target_q.device)
    return solve_wrist(q, target_q, iters=30, max_null_step=0.2)


def base_joint_targets(q_root: torch.Tensor, target_p: torch.Tensor, target_q: torch.Tensor):
    """Targets (N, 7) for the 3 prismatic + 4 revolute base joints to reach a world pose."""
    return torch.cat([target_p, solve_wrist(q_root[:, 3:], target_q)], dim=-1)
