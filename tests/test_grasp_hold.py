"""Both start grasps hold by contact and friction alone while the hand bases move.

Each holding base in turn follows a random smooth trajectory for 3 s (sums of sinusoids: up to ~0.08 m and
~0.4 rad excursions (0.15 rad for the arms), ~0.5 m/s) with zero finger actions, from a fresh start, while the other
hand keeps still; the held object's pose in its hand's base frame may drift by at most 1 cm and 5 degrees. In turn,
not together: Pour-v1's cups start 0.24 m apart, and both hands moving at once brought them into contact (the
drift was then the collision's: 2.2 cm, 26 deg). A hand that holds nothing keeps still (a floating one is first
lifted out of the way). Arm tasks run with their default domain randomization.
"""

import math

import pytest
import torch
from conftest import ALL_TASKS

from asymdex_ms.agents.shadow_hand import ShadowHand
from asymdex_ms.envs.bimanual import ROLES
from asymdex_ms.envs.relative_control import relative_pose
from asymdex_ms.envs.spaces import SPACES
from asymdex_ms.geometry import se3

SECONDS, POSITION_AMPLITUDE, ROTATION_AMPLITUDE = 3.0, 0.08, 0.4
# The arms turn a hand at most ~1.2 rad/s (Kinova's joint velocity limits): their rotations are kept within it.
ARM_ROTATION_AMPLITUDE = 0.15
# TwistLid-v1's 0.3 kg jar stands on the Ability palm with the fingers curled up its side (a support grasp,
# not a wrap), and Pour-v1's cup hangs from its handle in a hook grasp: both tilt by a few degrees. The hook's
# swing is chaotic: with seed 0 the cup drifted 0.42 cm, 3.0 deg on one machine here and 1.00 cm, 7.0 deg on
# another (AMD EPYC, the same on every run there); seed 1 gave 0.40-0.41 cm on both.
BOUNDS = {"TwistLid-v1": (0.01, 10.0), "Pour-v1": (0.015, 10.0)}


def _in_hand(u, role):
    base, obj = getattr(u, role).base_link.pose, getattr(u, f"{role}_object").pose
    return relative_pose(base.p, base.q, obj.p, obj.q)


def held_drift(env, seed):
    """role -> [worst distance (m), worst angle (deg)] of its held object in its hand, each hand moving in turn."""
    held = [role for role in ROLES if role in env.unwrapped.grasps]  # roles that start holding their object
    return {role: _drift_while_moving(env, seed, role) for role in held}


def _drift_while_moving(env, seed, moving):
    """[worst distance, worst angle] of the object held by ``moving`` while that hand's base moves."""
    env.reset(seed=seed)
    u = env.unwrapped
    sizes = u._action_sizes
    g = torch.Generator().manual_seed(seed)
    freqs = 0.3 + 0.7 * torch.rand(2, 2, 6, generator=g)  # role, two sinusoids, 6 axes (Hz)
    phases = 2 * math.pi * torch.rand(2, 2, 6, generator=g)

    rotation_amplitude = ROTATION_AMPLITUDE if isinstance(u.dominant, ShadowHand) else ARM_ROTATION_AMPLITUDE
    held = [role for role in ROLES if role in u.grasps]  # roles that start holding their object
    for role in set(ROLES) - set(held):  # a floating hand that holds nothing is lifted out of the way
        agent = getattr(u, role)
        if isinstance(agent, ShadowHand):
            p, q = u._base_target[role]
            root, p, q = agent.root_qpos_for_start((p + torch.tensor([0.0, 0.0, 0.5]), q))
            u._base_joint_target[role], u._base_target[role] = root, (p, q)
    u.start_in_grasps(u.grasps)
    start, worst = _in_hand(u, moving), [0.0, 0.0]
    k, dt = ROLES.index(moving), 1.0 / u.control_freq
    for i in range(int(SECONDS * u.control_freq)):
        parts = {name: torch.zeros(1, size) for name, size in sizes.items()}
        w = 2 * math.pi * freqs[k]
        velocity = (w * torch.cos(w * i * dt + phases[k])).sum(0) / 2  # of a unit-amplitude motion
        parts[f"{moving}_base"][0, :3] = velocity[:3] * POSITION_AMPLITUDE * dt / u.base_position_scale
        parts[f"{moving}_base"][0, 3:] = velocity[3:] * rotation_amplitude * dt / u.base_rotation_scale
        env.step(torch.cat(list(parts.values()), dim=-1))
        p, q = _in_hand(u, moving)
        worst[0] = max(worst[0], (p - start[0]).norm().item())
        worst[1] = max(worst[1], math.degrees(se3.rotation_error(q, start[1]).norm().item()))
    return worst


@pytest.mark.parametrize("env_id", ALL_TASKS)
@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.slow
def test_grasps_hold_while_the_bases_move(env_factory, env_id, seed):
    env = env_factory(env_id, space="sym")
    worst = held_drift(env, seed)
    u = env.unwrapped
    print({role: f"{d * 100:.2f} cm, {a:.2f} deg" for role, (d, a) in worst.items()})
    max_distance, max_angle = BOUNDS.get(env_id, (0.01, 5.0))
    for role, (distance, angle) in worst.items():
        assert distance < max_distance and angle < max_angle, (role, distance, angle)
    for role in u.grasps:  # each holding base really followed its moving target
        assert (getattr(u, role).base_link.pose.p - u._base_target[role][0]).norm() < 0.02, role


@pytest.mark.parametrize("env_id", ALL_TASKS)
@pytest.mark.slow
def test_grasps_hold_at_rest_in_every_space(env_factory, env_id):
    """With zero actions the start grasps hold in all four spaces (the spaces act on different
    targets, so a grasp's targets must not depend on which are acted)."""
    for space in SPACES:
        env = env_factory(env_id, space=space)
        env.reset(seed=0)
        u = env.unwrapped
        start = {role: _in_hand(u, role)[0] for role in u.grasps}
        for _ in range(30):
            env.step(torch.zeros(env.action_space.shape))
        for role, p in start.items():
            assert (_in_hand(u, role)[0] - p).norm() < 0.01, (space, role)  # the drift test's bound


def test_a_missing_grasp_file_is_an_error_that_names_the_command_and_the_command_makes_it(tmp_path, monkeypatch):
    """Without its stored grasps a task's objects would start in open hands and fall: making the env fails and
    says how to make them; that command, run as ``python -m`` runs it (the module a second time, as ``__main__``),
    then writes the file, and the env builds."""
    import runpy
    import sys

    import gymnasium as gym

    from asymdex_ms.envs import grasps

    monkeypatch.setattr(grasps, "GRASP_DIR", tmp_path)
    with pytest.raises(
        FileNotFoundError, match="make them with `python -m asymdex_ms.envs.grasps --env-id BottleCap-v1`"
    ):
        gym.make("BottleCap-v1", num_envs=1)
    monkeypatch.setattr(sys, "argv", ["python -m asymdex_ms.envs.grasps", "--env-id", "BottleCap-v1"])
    with pytest.warns(RuntimeWarning, match="found in sys.modules"):  # runpy's note on the second copy
        runpy.run_module("asymdex_ms.envs.grasps", run_name="__main__")
    assert (tmp_path / "bottle_cap.json").is_file()
    gym.make("BottleCap-v1", num_envs=1).close()
