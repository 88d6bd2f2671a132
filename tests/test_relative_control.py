"""Eq. 1 (relative_control.py) and the SE(3) helpers it rests on."""

import math

import pytest
import torch
from mani_skill.utils.geometry.rotation_conversions import random_quaternions

from asymdex_ms.envs.relative_control import relative_pose, split_relative_command
from asymdex_ms.geometry import se3


def random_poses(n, generator, scale=0.5):
    p = (torch.rand(n, 3, generator=generator) * 2 - 1) * scale
    torch.manual_seed(int(torch.randint(0, 2**31, (1,), generator=generator)))
    return p, random_quaternions(n)


def same_rotation(q1, q2, atol):
    return bool((se3.rotation_error(q1, q2).norm(dim=-1) < atol).all())


def test_log_exp_round_trip():
    g = torch.Generator().manual_seed(0)
    p, q = random_poses(256, g)
    p2, q2 = se3.exp(se3.log(p, q))
    assert torch.allclose(p2, p, atol=1e-5)
    assert same_rotation(q2, q, 1e-5)


@pytest.mark.parametrize("angle", [0.0, 1e-5, 1e-3, 1e-2, 0.2, 0.3, 1.0, 3.0, math.pi])
def test_exp_and_log_keep_float32_precision(angle):
    """The left Jacobian's coefficients in float32 against float64, at every angle: their plain forms lose digits to
    cancellation at small angles ((1 - cos t) / t^2 was off by ~1e-4 at t = 1e-3)."""
    g = torch.Generator().manual_seed(2)
    w = torch.nn.functional.normalize(torch.randn(256, 3, generator=g), dim=-1) * angle
    twist = torch.cat([torch.randn(256, 3, generator=g), w], -1)
    p, q = se3.exp(twist)
    p64, _ = se3.exp(twist.double())
    assert (p.double() - p64).abs().max() < 2e-6
    assert (se3.log(p, q).double() - se3.log(p.double(), q.double())).abs().max() < 2e-6


def test_power_splits_a_displacement():
    g = torch.Generator().manual_seed(1)
    p, q = random_poses(64, g)
    twist = se3.log(p, q)
    a, b = se3.exp(0.3 * twist), se3.exp(0.7 * twist)  # T**0.3 and T**0.7, as Eq. 1 splits a displacement
    p2, q2 = se3.pose_mul(*a, *b)
    assert torch.allclose(p2, p, atol=1e-5) and same_rotation(q2, q, 1e-5)


@pytest.mark.parametrize("alpha", [0.0, 0.25, 0.5, 1.0])
def test_split_reaches_the_commanded_relative_pose(alpha):
    """Whatever alpha, moving both hands by (W_d, W_f) puts the dominant base exactly at the command."""
    g = torch.Generator().manual_seed(2)
    P_f = random_poses(128, g)
    xi_d = random_poses(128, g)
    delta_p = (torch.rand(128, 3, generator=g) * 2 - 1) * 0.05
    delta_rot = (torch.rand(128, 3, generator=g) * 2 - 1) * 0.5
    W_d, W_f = split_relative_command(P_f, xi_d, delta_p, delta_rot, alpha)
    new_xi_d = se3.pose_mul(*W_d, *xi_d)
    new_P_f = se3.pose_mul(*W_f, *P_f)  # the held object moves with the facilitating hand
    before = relative_pose(*P_f, *xi_d)
    after = relative_pose(*new_P_f, *new_xi_d)
    assert torch.allclose(after[0], before[0] + delta_p, atol=1e-4)
    commanded_q = se3.quaternion_multiply(se3.axis_angle_to_quaternion(delta_rot), before[1])
    assert same_rotation(after[1], commanded_q, 1e-4)
    # alpha decides who moves: 1 -> facilitating stays, 0 -> dominant stays
    moved = {name: se3.log(*w).norm(dim=-1) for name, w in (("d", W_d), ("f", W_f))}
    if alpha == 1.0:
        assert moved["f"].max() < 1e-5 and moved["d"].min() > 0
    if alpha == 0.0:
        assert moved["d"].max() < 1e-5 and moved["f"].min() > 0


def test_rotation_is_about_the_dominant_base():
    """A pure relative rotation leaves the dominant base's relative position unchanged (no swing)."""
    P_f = (torch.zeros(1, 3), torch.tensor([[1.0, 0, 0, 0]]))
    xi_d = (torch.tensor([[0.3, 0.0, 0.1]]), torch.tensor([[1.0, 0, 0, 0]]))
    W_d, _ = split_relative_command(P_f, xi_d, torch.zeros(1, 3), torch.tensor([[0.0, 0.0, math.pi / 2]]), 1.0)
    p, q = se3.pose_mul(*W_d, *xi_d)
    assert torch.allclose(p, xi_d[0], atol=1e-6)
    assert abs(se3.axis_angle(q)[0, 2].item() - math.pi / 2) < 1e-5
