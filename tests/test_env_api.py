"""The tasks behave like ManiSkill tasks: spaces, obs modes, determinism, state, errors."""

import numpy as np
import pytest
import torch
from conftest import ALL_TASKS, ARM_TASKS, NO_RANDOMIZATION, SHADOW_TASKS, make

from asymdex_ms.envs.spaces import ROLES, SPACES
from asymdex_ms.geometry.poses import world_pose

PAPER_DIMS = {"sym": (176, 52), "asym": (108, 32), "rel": (163, 46), "asymdex": (88, 26)}
# Appendix D (Allegro facilitating hand, as in the paper's simulation), and with the Ability hand (10 observed,
# 6 acted joints): the same formulas.
ARM_DIMS = {
    "allegro": {"sym": (60, 44), "asym": (44, 28), "rel": (53, 38), "asymdex": (30, 22)},
    "ability": {"sym": (54, 34), "asym": (44, 28), "rel": (47, 28), "asymdex": (30, 22)},
}


@pytest.mark.parametrize("env_id", SHADOW_TASKS)
@pytest.mark.parametrize("space", list(PAPER_DIMS))
def test_paper_dimensions(env_factory, env_id, space):
    env = env_factory(env_id, space=space)
    obs, _ = env.reset(seed=0)
    assert (obs.shape[-1], env.action_space.shape[-1]) == PAPER_DIMS[space]
    assert env.unwrapped.single_action_space.shape == (PAPER_DIMS[space][1],)


def test_the_previous_action_is_observed_as_the_kwarg_says(env_factory):
    for value, dims in ((False, (62, 26)), ("true", (88, 26))):
        env = env_factory("Switch-v1", obs_previous_action=value)
        obs, _ = env.reset(seed=0)
        assert (obs.shape[-1], env.action_space.shape[-1]) == dims
    with pytest.raises(ValueError, match="obs_previous_action must be true or false"):
        make("Switch-v1", obs_previous_action="maybe")


@pytest.mark.parametrize("env_id", ARM_TASKS)
@pytest.mark.parametrize("hand", list(ARM_DIMS))
@pytest.mark.slow
def test_arm_task_dimensions(env_factory, env_id, hand):
    for space, dims in ARM_DIMS[hand].items():
        env = env_factory(env_id, space=space, facilitating_hand=hand)
        obs, _ = env.reset(seed=0)
        assert (obs.shape[-1], env.action_space.shape[-1]) == dims, space


@pytest.mark.parametrize("space", list(PAPER_DIMS))
@pytest.mark.slow
def test_state_dict_names_the_flat_state(env_factory, space):
    flat = env_factory(space=space)
    named = env_factory(space=space, obs_mode="state_dict")
    obs, _ = flat.reset(seed=3)
    obs_dict, _ = named.reset(seed=3)
    expected = list(SPACES[space].observation) + ["prev_action"]
    assert list(obs_dict) == ["agent", "extra"] and obs_dict["agent"] == {}  # ManiSkill's layout
    assert list(obs_dict["extra"]) == expected
    assert torch.allclose(torch.cat(list(obs_dict["extra"].values()), dim=-1), obs)


@pytest.mark.parametrize(
    "env_id, dominant_object, facilitating_object",
    [
        ("BlockInCup-v1", "block", "cup"),
        ("Stack-v1", "cup_d", "cup_f"),
        ("BottleCap-v1", "cap", "bottle"),
        ("Switch-v1", "button", "switch"),
        ("BlockInCupArm-v1", "block", "cup"),
        ("Pour-v1", "cup_d", "cup_f"),
        ("TwistLid-v1", "lid", "jar"),
    ],
)
def test_roles_are_exposed(env_factory, env_id, dominant_object, facilitating_object):
    u = env_factory(env_id).unwrapped
    if env_id in SHADOW_TASKS:
        assert u.dominant.uid == "shadow_hand_right" and u.facilitating.uid == "shadow_hand_left"
        assert u.dominant.base_link.name.endswith("forearm")
    else:
        assert u.dominant.uid == "kinova_gen3_allegro" and u.facilitating.uid == "kinova_gen3_ability"
    assert u.dominant_object is getattr(u, dominant_object)
    assert u.facilitating_object is getattr(u, facilitating_object)


def test_asymdex_observation_is_relative_to_P_f(env_factory):
    env = env_factory(obs_mode="state_dict")
    obs, _ = env.reset(seed=1)
    u = env.unwrapped
    P_f = u.cup.pose
    base = u.dominant.base_link.pose
    world = (P_f * _pose_from(obs["extra"]["dominant_base_in_P_f"])).p
    assert torch.allclose(world, base.p, atol=1e-5)


def _pose_from(x):
    from mani_skill.utils.structs.pose import Pose

    return Pose.create_from_pq(x[:, :3], x[:, 3:])


@pytest.mark.parametrize("obs_mode", ["rgb", "rgbd"])
def test_camera_observations(env_factory, obs_mode):
    env = env_factory(obs_mode=obs_mode)
    obs, _ = env.reset(seed=0)
    camera = obs["sensor_data"]["base_camera"]
    assert camera["rgb"].shape == (1, 128, 128, 3)
    assert camera["rgb"].float().std() > 5  # a real image, not a blank one
    if obs_mode == "rgbd":
        assert camera["depth"].shape == (1, 128, 128, 1)
    obs, *_ = env.step(torch.zeros(env.action_space.shape))
    assert obs["extra"]["dominant_qpos"].shape == (1, 24)


@pytest.mark.parametrize("env_id", ALL_TASKS)
@pytest.mark.slow
def test_render_rgb_array(env_factory, env_id):
    env = env_factory(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (1, 512, 512, 3) and frame.float().std() > 5


def _rollout(env, seed, steps=15):
    obs, _ = env.reset(seed=seed)
    g = torch.Generator().manual_seed(seed)
    out = [obs]
    for _ in range(steps):
        obs, *_ = env.step(torch.rand(env.action_space.shape, generator=g) * 2 - 1)
        out.append(obs)
    return torch.stack(out)


@pytest.mark.parametrize("env_id", ALL_TASKS)
@pytest.mark.slow
def test_seeded_reset_is_deterministic(env_factory, env_id):
    """Same seed: the same start state; and from a fresh env, the same trajectory, bit for bit, with the
    task's default domain randomization (noise is drawn from a generator seeded by reset).
    (Within one env, PhysX keeps contact caches across resets, so later steps may differ slightly.)"""
    env = env_factory(env_id, space="sym")
    a = _rollout(env, 7)
    assert torch.equal(env.reset(seed=7)[0], a[0])
    assert torch.equal(_rollout(env_factory(env_id, space="sym"), 7), a)
    assert not torch.allclose(_rollout(env, 8)[0], a[0])


@pytest.mark.parametrize("env_id", ALL_TASKS)
def test_state_round_trip(env_factory, env_id):
    # without randomization: noise is drawn afresh on every step, not part of the state
    env = env_factory(env_id, space="asymdex", **NO_RANDOMIZATION)
    _rollout(env, 5, steps=5)
    state = env.unwrapped.get_state_dict()
    obs_then = env.unwrapped.get_obs()
    for _ in range(5):
        env.step(torch.rand(env.action_space.shape) * 2 - 1)
    env.unwrapped.set_state_dict(state)
    assert torch.allclose(env.unwrapped.get_obs(), obs_then, atol=1e-5)
    # and the restored env continues exactly like the original did
    a = torch.full(env.action_space.shape, 0.3)
    env.unwrapped.set_state_dict(state)
    first, *_ = env.step(a)
    env.unwrapped.set_state_dict(state)
    second, *_ = env.step(a)
    # PhysX warm-starts contacts from its cache, which the state does not hold; Pour-v1's 27 resting beans
    # make that visible (measured up to 2e-4 after unrelated steps in between)
    tolerance = 1e-3 if env_id == "Pour-v1" else 1e-5
    assert torch.allclose(first, second, atol=tolerance), (first - second).abs().max()


@pytest.mark.parametrize("env_id", ALL_TASKS)
def test_first_steps_are_calm(env_factory, env_id):
    """Nothing starts intersecting: with zero actions the objects move < 2 cm in the first 10 steps
    (an intersection at reset throws them at > 1 m/s). Grasps are made with the hand at its nominal
    pose, so at a rolled start a held object first settles: up to ~1.7 cm at the bottle's cap.
    Displacement, not velocity: PhysX reports ~0.2 m/s of contact jitter on the held bottle."""
    env = env_factory(env_id, space="sym")
    u = env.unwrapped
    for seed in range(3):
        env.reset(seed=seed)
        start = [obj.pose.p.clone() for obj in (u.dominant_object, u.facilitating_object)]
        for _ in range(10):
            obs, *_ = env.step(torch.zeros(env.action_space.shape))
        assert torch.isfinite(obs).all()
        for obj, p in zip((u.dominant_object, u.facilitating_object), start, strict=True):
            assert (obj.pose.p - p).norm() < 0.02, (seed, obj.name)


@pytest.mark.parametrize("env_id", ["BottleCap-v1", "BlockInCupArm-v1"])
def test_drive_targets_are_set_as_maniskill_sets_them(env_factory, env_id):
    """The agents' CPU shortcut (`hand_agent._DirectCPUTargets`) sets the very targets ManiSkill's own path sets,
    for every controller of both hands (the arm task's Ability hand has the mimic controller)."""
    env = env_factory(env_id, facilitating_hand="ability") if env_id in ARM_TASKS else env_factory(env_id)
    env.reset(seed=0)
    g = torch.Generator().manual_seed(0)
    for agent in env.unwrapped.agent.agents:
        for name, controller in agent.controller.controllers.items():
            index = controller.active_joint_indices
            low, high = agent.robot.get_qlimits()[0, index].clamp(-3.0, 3.0).unbind(-1)
            targets = (low + (high - low) * torch.rand(len(index), generator=g)).unsqueeze(0)
            controller.set_drive_targets(targets)
            ours = agent.robot.get_drive_targets()[:, index].clone()
            agent.robot.set_joint_drive_targets(targets, controller.joints, index)  # ManiSkill's path
            assert torch.equal(ours, agent.robot.get_drive_targets()[:, index]), (agent.uid, name)
            assert torch.allclose(ours, targets), (agent.uid, name)


@pytest.mark.parametrize("env_id", ["Switch-v1", "Pour-v1"])
def test_poses_are_read_as_maniskill_reads_them(env_factory, env_id):
    """The CPU shortcut of `poses.world_pose` gives ManiSkill's `pose` to the bit: every link of both robots, the
    task's objects (Switch-v1's are links of one articulation, Pour-v1's actors) and a merged actor (the beans),
    after steps that moved them."""
    env = env_factory(env_id)
    u = env.unwrapped
    env.reset(seed=0)
    g = torch.Generator().manual_seed(0)
    for _ in range(5):
        env.step(torch.rand(env.action_space.shape, generator=g) * 2 - 1)
    bodies = [*u.dominant.robot.links, *u.facilitating.robot.links, u.dominant_object, u.facilitating_object]
    for body in bodies + ([u.bean_view] if env_id == "Pour-v1" else []):
        p, q = world_pose(body)
        assert torch.equal(p, body.pose.p) and torch.equal(q, body.pose.q), body.name
        assert p.dtype == body.pose.p.dtype and p.shape == body.pose.p.shape


def test_both_floating_bases_are_tracked_in_one_call_as_each_alone(env_factory):
    """The env tracks both Shadow bases in one call on their rows (`HandAgent.tracks_like`): each hand gets the very
    targets its own call gives. An arm tracks only its own base."""
    env = env_factory("BottleCap-v1")
    u = env.unwrapped
    env.reset(seed=0)
    g = torch.Generator().manual_seed(0)
    agents = [u.dominant, u.facilitating]
    roots = [u._base_joint_target[r] + 0.3 * torch.randn(1, 7, generator=g) for r in ROLES]
    unit = torch.nn.functional.normalize
    poses = [(torch.rand(1, 3, generator=g), unit(torch.randn(1, 4, generator=g))) for _ in ROLES]
    assert agents[0].tracks_like(agents[1])
    both = agents[0].track_base(torch.cat(roots), *(torch.cat(x) for x in zip(*poses, strict=True)))
    for i, agent in enumerate(agents):
        for alone, row in zip(agent.track_base(roots[i], *poses[i]), both, strict=True):
            assert torch.equal(alone, row[i : i + 1])
    arm = env_factory("TwistLid-v1").unwrapped
    assert not arm.dominant.tracks_like(arm.facilitating) and not agents[0].tracks_like(arm.dominant)
    # a step tracks the Shadow bases in one call, on both hands' rows, and each arm in a call of its own
    for task, expected in ((u, [2]), (arm, [1, 1])):
        rows = {agent: [] for agent in (task.dominant, task.facilitating)}
        for agent, calls in rows.items():
            track = agent.track_base
            agent.track_base = lambda root, p, q, track=track, calls=calls: calls.append(len(p)) or track(root, p, q)
        task.reset(seed=0)
        task.step(torch.zeros(task.action_space.shape))
        assert [n for calls in rows.values() for n in calls] == expected


def test_nan_action_raises(env_factory):
    env = env_factory()
    env.reset(seed=0)
    action = torch.zeros(env.action_space.shape)
    action[0, 3] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        env.step(action)


def test_wrong_action_size_raises(env_factory):
    env = env_factory(space="asymdex")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="26"):
        env.step(np.zeros(52))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(space="both"), "valid spaces are \\['asym', 'asymdex', 'rel', 'sym'\\]"),
        (dict(alpha=1.5), "alpha must be in \\[0, 1\\]"),
        (dict(alpha=-0.1), "alpha must be in \\[0, 1\\]"),
        (dict(colour="red"), "unknown kwargs \\['colour'\\]; valid kwargs are .*'alpha'.*'space'"),
        (dict(control_mode="pd_joint_delta_pos"), "valid: 'pd_joint_pos'"),
        (dict(env_id="TwistLid-v1", facilitating_hand="shadow"), "valid: \\['ability', 'allegro'\\]"),
        (dict(env_id="Pour-v1", robot_uids="panda"), "the arm tasks choose their robots"),
        (
            dict(env_id="BlockInCupArm-v1", facilitating="allegro"),
            "unknown kwargs \\['facilitating'\\].*'facilitating_hand'",
        ),
    ],
)
def test_bad_kwargs_raise(kwargs, message):
    with pytest.raises(ValueError, match=message):
        make(**kwargs)
