"""Pose control of a floating hand base without gimbal lock.

A floating base is three prismatic joints (world x, y, z) followed by FOUR revolute joints about the
local axes z, x, y, z, all through the base origin. Three revolute joints (Euler angles) lose a
rotational degree of freedom when the middle one reaches +-90 deg, so a base driven by them
cannot follow some small rotations (gimbal lock). With a fourth, redundant joint, the controller
solves the orientation by damped least squares and uses the redundancy to climb the wrist's
manipulability, which keeps it away from singular configurations: every orientation is reachable
and tracked smoothly. All functions are batched over environments.
"""
import torch

from mani_skill.utils.geometry.rotation_conversions import (
    axis_angle_to_matrix,
    matrix_to_euler_angles,
    matrix_to_quaternion,
    quaternion_to_matrix,
)

from asymdex_ms.envs import se3

AXES = torch.eye(3)[[2, 0, 1, 2]]  # local axes of the four revolute joints: z, x, y, z


def wrist_frames(q_rot: torch.Tensor):
    """World rotations after each revolute joint and the world axis of each joint.

    q_rot: (N, 4) -> (R (N, 3, 3) final rotation, axes (N, 3, 4) world joint axes).
    """
    R = torch.eye(3, dtype=q_rot.dtype, device=q_rot.device).expand(len(q_rot), 3, 3)
    axes = []
    local = AXES.to(q_rot)
    for i in range(4):
        axes.append(R @ local[i])
        R = R @ axis_angle_to_matrix(local[i] * q_rot[:, i : i + 1])
    return R, torch.stack(axes, dim=-1)


def manipulability(axes: torch.Tensor) -> torch.Tensor:
    """det(J J^T) of the angular Jacobian J = the joints' world axes; 0 at a singularity."""
    return torch.linalg.det(axes @ axes.transpose(1, 2))


def solve_wrist(q_rot: torch.Tensor, target_q: torch.Tensor, iters: int = 3, damping: float = 0.05):
    """Revolute joint targets (N, 4) near ``q_rot`` that put the base at orientation ``target_q``."""
    target_R = quaternion_to_matrix(target_q)
    eye3 = torch.eye(3, dtype=q_rot.dtype, device=q_rot.device)
    eye4 = torch.eye(4, dtype=q_rot.dtype, device=q_rot.device)
    q = q_rot.clone()
    for _ in range(iters):
        R, J = wrist_frames(q)
        err = se3.rotation_error(matrix_to_quaternion(target_R), matrix_to_quaternion(R))
        JJt = J @ J.transpose(1, 2)
        J_pinv = J.transpose(1, 2) @ torch.linalg.inv(JJt + damping**2 * eye3)
        dq = (J_pinv @ err.unsqueeze(-1)).squeeze(-1)
        # Null-space motion up the manipulability gradient (finite differences, 4 evaluations).
        h = 1e-3
        w0 = manipulability(J)
        grad = torch.stack(
            [(manipulability(wrist_frames(q + h * eye4[i])[1]) - w0) / h for i in range(4)], dim=-1
        )
        null = eye4 - J_pinv @ J
        dq = dq + 0.1 * (null @ grad.unsqueeze(-1)).squeeze(-1)
        q = q + dq
    return q


def initial_wrist(target_q: torch.Tensor) -> torch.Tensor:
    """Revolute joint values for an orientation, for resets: Z-X-Y Euler angles, 4th joint 0,
    then polished away from singularities by ``solve_wrist``."""
    euler = matrix_to_euler_angles(quaternion_to_matrix(target_q), "ZXY")
    q = torch.cat([euler, torch.zeros_like(euler[:, :1])], dim=-1)
    return solve_wrist(q, target_q, iters=5)


def base_joint_targets(q_root: torch.Tensor, target_p: torch.Tensor, target_q: torch.Tensor):
    """Targets (N, 7) for the 3 prismatic + 4 revolute base joints to reach a world pose."""
    return torch.cat([target_p, solve_wrist(q_root[:, 3:], target_q)], dim=-1)
