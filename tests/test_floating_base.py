"""The 4-joint wrist of the floating base reaches every orientation and tracks through Euler singularities."""

import math

import torch
from mani_skill.utils.geometry.rotation_conversions import random_quaternions

from asymdex_ms.agents import floating_base
from asymdex_ms.geometry import se3


def orientation_error(q_joints, target_q):
    R, _ = floating_base.wrist_frames(q_joints)
    return se3.rotation_vector(se3.quaternion_to_matrix(target_q) @ R.transpose(1, 2)).norm(dim=-1)


def test_every_orientation_is_reachable():
    torch.manual_seed(0)
    targets = random_quaternions(2000)
    q = floating_base.initial_wrist(targets)
    assert orientation_error(q, targets).max() < 2e-3
    assert floating_base.manipulability(floating_base.wrist_frames(q)[1]).min() > 0.5


def test_tracking_through_the_euler_singularity():
    """Pitching the base by 180 deg about the joint-2 axis passes where a 3-joint (Euler) wrist locks."""
    n = 64
    torch.manual_seed(1)
    axes = torch.nn.functional.normalize(torch.randn(n, 3), dim=-1)
    axes[0] = torch.tensor([1.0, 0.0, 0.0])  # straight through q2 = +-90 deg of the z-x-y chain
    target = torch.tensor([[1.0, 0.0, 0.0, 0.0]]).repeat(n, 1)
    q = torch.zeros(n, 4)
    worst_error, worst_manipulability = 0.0, math.inf
    for _ in range(120):  # 0.05 rad per step, the base rotation rate limit: 6 rad in all
        target = se3.quaternion_multiply(se3.axis_angle_to_quaternion(0.05 * axes), target)
        q = floating_base.solve_wrist(q, target)
        worst_error = max(worst_error, orientation_error(q, target).max().item())
        worst_manipulability = min(
            worst_manipulability, floating_base.manipulability(floating_base.wrist_frames(q)[1]).min().item()
        )
    assert worst_error < 0.01  # within a fifth of one step's rotation, every step
    assert worst_manipulability > 0.3  # never near a singular configuration


def test_three_joint_euler_chain_would_lock():
    """The reason for the fourth joint: at q2 = 90 deg the first three axes span only a plane."""
    # in float64: in float32 the determinant of the singular product is rounding noise of ~eps (1e-7) times its
    # terms (measured 5e-9 on one CPU, 2e-17 in float64), whichever SIMD path the CPU takes
    q = torch.tensor([[0.3, math.pi / 2, -0.2, 0.0]], dtype=torch.float64)
    _, J = floating_base.wrist_frames(q)
    assert floating_base.manipulability(J[:, :, :3]) < 1e-12
    assert floating_base.manipulability(J) > 0.5
    # and the controller's float32 sees it as singular too, far below any configuration it steers through (> 0.3)
    _, J32 = floating_base.wrist_frames(q.float())
    assert floating_base.manipulability(J32[:, :, :3]) < 1e-4


def test_closed_forms_match_linear_algebra():
    """The wrist solve's closed forms: the cofactors span the Jacobian's null space and their squares sum to
    det(J J^T); the adjugate solve matches LAPACK's."""
    torch.manual_seed(2)
    q = torch.randn(500, 4, dtype=torch.float64)
    _, J = floating_base.wrist_frames(q)
    n = floating_base._cofactors(J)
    assert (J @ n.unsqueeze(-1)).abs().max() < 1e-12
    assert torch.allclose((n**2).sum(-1), floating_base.manipulability(J), atol=1e-12)
    A = J @ J.transpose(1, 2) + 0.05**2 * torch.eye(3, dtype=torch.float64)
    e = torch.randn(500, 3, dtype=torch.float64)
    assert torch.allclose(floating_base._solve3(A, e), torch.linalg.solve(A, e.unsqueeze(-1)).squeeze(-1), atol=1e-9)
