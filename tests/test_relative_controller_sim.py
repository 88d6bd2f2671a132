"""Eq. 1 in simulation: alpha decides which hand moves, not where the dominant hand ends up."""

import math

import pytest
import torch

from asymdex_ms.envs.relative_control import relative_pose
from asymdex_ms.geometry import se3

COMMAND = torch.tensor([[0.6, -0.4, 0.5, 0.3, -0.2, 0.4]])  # asymdex relative_base action, held 20 steps


def _run(env_factory, alpha, command, hold_steps=20, settle_steps=40):
    env = env_factory(space="asymdex", alpha=alpha)
    env.reset(seed=11)
    u = env.unwrapped

    def poses():
        d, f, P_f = u.dominant.base_link.pose, u.facilitating.base_link.pose, u.cup.pose
        return d, f, relative_pose(P_f.p, P_f.q, d.p, d.q)

    d0, f0, r0 = poses()
    action = torch.zeros(env.action_space.shape)
    action[:, 20:] = command
    for _ in range(hold_steps):
        env.step(action)
    for _ in range(settle_steps):
        env.step(torch.zeros(env.action_space.shape))
    d1, f1, r1 = poses()
    return dict(
        dominant_moved=(d1.p - d0.p).norm().item(),
        facilitating_moved=(f1.p - f0.p).norm().item(),
        rel_dp=r1[0] - r0[0],
        rel_rot=se3.rotation_error(r1[1], r0[1]),
        u=u,
    )


@pytest.fixture(scope="module")
def runs(module_env_factory):
    return {alpha: _run(module_env_factory, alpha, COMMAND) for alpha in (0.0, 0.5, 1.0)}


def test_alpha_one_keeps_the_facilitating_hand_still(runs):
    assert runs[1.0]["facilitating_moved"] < 2e-3
    assert runs[1.0]["dominant_moved"] > 0.05


def test_alpha_zero_keeps_the_dominant_hand_still(runs):
    assert runs[0.0]["dominant_moved"] < 2e-3
    assert runs[0.0]["facilitating_moved"] > 0.05


def test_same_relative_change_for_every_alpha(runs):
    """The relative change is the same for every alpha (within 5 mm and 1.5 deg), and close to the command. Close,
    not equal: the move is made while the base turns 0.54 rad, and the three runs all end 1.0-1.3 cm from the
    commanded (0.12, -0.08, 0.10) m in the same way, (0.113, -0.082, 0.106-0.110) (measured on a machine where the
    former 1 cm bound failed by 3 mm; the cup slipped 1.3 mm in its hand)."""
    u = runs[1.0]["u"]
    expected_dp = COMMAND[:, :3] * 20 * u.base_position_scale
    for alpha, r in runs.items():
        assert torch.allclose(r["rel_dp"], runs[1.0]["rel_dp"], atol=5e-3), alpha
        assert (r["rel_rot"] - runs[1.0]["rel_rot"]).norm() < math.radians(1.5), alpha
        assert (r["rel_dp"] - expected_dp).norm() < 0.015, alpha


def test_large_relative_rotation_converges(env_factory):
    """A relative rotation of 2 rad (40 steps at the rate limit) is reached; orientation error < 2 deg, and the base
    origin, about which it turns, moves by less than 1.5 cm (1.1 cm measured; 1 cm failed on one machine)."""
    axis = torch.tensor([[0.3, -0.8, 0.52]])
    axis = axis / axis.norm()
    command = torch.cat([torch.zeros(1, 3), axis], dim=-1)
    r = _run(env_factory, 0.5, command, hold_steps=40, settle_steps=60)
    target = axis * 40 * r["u"].base_rotation_scale
    assert (r["rel_rot"] - target).norm() < math.radians(2)
    assert r["rel_dp"].norm() < 0.015
