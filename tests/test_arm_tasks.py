"""The Kinova arm agents and the arm tasks: kinematics, IK, the Ability hand's linkage, the tasks' own
measurements (beans, lid angle) and domain randomization."""

import numpy as np
import pytest
import torch
from conftest import NO_RANDOMIZATION

from asymdex_ms.agents.arm_kinematics import ArmChain
from asymdex_ms.agents.kinova_gen3 import IK_TOLERANCE, KinovaGen3AbilityLeft, KinovaGen3AllegroRight
from asymdex_ms.assets.arm_hand import ensure_arm_hand
from asymdex_ms.envs.randomization import FRICTION_RANGE, OBSERVATION_NOISE
from asymdex_ms.geometry import se3


@pytest.fixture(scope="module")
def arm_env(module_env_factory):
    env = module_env_factory("BlockInCupArm-v1", space="sym", **NO_RANDOMIZATION)
    env.reset(seed=0)
    return env


@pytest.mark.parametrize("role", ["dominant", "facilitating"])
def test_arm_kinematics_match_the_simulator(arm_env, role):
    """Our forward kinematics (used by the IK) gives the simulated hand base pose at random joint angles."""
    u = arm_env.unwrapped
    agent = getattr(u, role)
    g = torch.Generator().manual_seed(0)
    for _ in range(5):
        arm_q = (torch.rand(1, 7, generator=g) * 2 - 1) * 2.0
        qpos = agent.robot.get_qpos().clone()
        qpos[:, agent.root_qpos_index] = arm_q
        agent.robot.set_qpos(qpos)
        p, q = agent.base_pose(arm_q)
        link = agent.base_link.pose
        assert torch.allclose(p, link.p, atol=1e-5)
        assert se3.rotation_error(q, link.q).norm() < 1e-4


@pytest.mark.slow
def test_ik_tracks_feasible_targets(arm_env):
    """Random feasible base targets (the pose at random joint angles near the start) are reached by the
    velocity-capped IK within 1 mm / 0.01 rad in at most 2 s of control steps; prints median / 95th."""
    u = arm_env.unwrapped
    agent = u.dominant
    g = torch.Generator().manual_seed(1)
    n = 200
    start = u.hand_starts["dominant"].nominal().expand(n, -1).clone()
    goal_q = start + (torch.rand(n, 7, generator=g) * 2 - 1) * 0.4
    goal_p, goal_q_pose = agent.base_pose(goal_q)
    root = start
    for _ in range(120):
        root, p, q, unreachable = agent.track_base(root, goal_p, goal_q_pose)
    reached_p, reached_q = agent.base_pose(root)
    position = (reached_p - goal_p).norm(dim=-1)
    rotation = se3.rotation_error(reached_q, goal_q_pose).norm(dim=-1)
    print(
        f"IK: position error median {position.median() * 1000:.3f} mm, 95th {position.quantile(0.95) * 1000:.3f} mm; "
        f"rotation median {rotation.median():.2e} rad, 95th {rotation.quantile(0.95):.2e} rad"
    )
    assert position.quantile(0.95) < 1e-3 and rotation.quantile(0.95) < 1e-2
    assert not unreachable.any()


@pytest.mark.parametrize("agent", [KinovaGen3AllegroRight, KinovaGen3AbilityLeft], ids=lambda a: a.hand)
def test_one_env_ik_on_pinocchio_matches_the_batched_torch_solve(agent):
    """The CPU sim's single env solves its IK on SAPIEN's pinocchio, the GPU sim's batch in torch ops: the same
    steps, so the same result to float32's precision, also from near the joint limits and for targets that take
    every iteration."""
    chain = ArmChain(ensure_arm_hand(agent.hand), agent.base_link_name)
    g = torch.Generator().manual_seed(0)
    for k in range(40):
        q = torch.maximum(torch.minimum((torch.rand(1, 7, generator=g) * 2 - 1) * 2.5, chain.upper), chain.lower)
        p, R, _, _ = chain.forward(q)
        reach = 0.1 if k % 2 else 0.002
        turn = se3.quaternion_to_matrix(
            se3.axis_angle_to_quaternion((torch.rand(1, 3, generator=g) * 2 - 1) * 5 * reach)
        )
        args = (q, p + (torch.rand(1, 3, generator=g) * 2 - 1) * reach, turn @ R)
        kwargs = dict(iters=5, tolerance=IK_TOLERANCE, damping=0.05)
        one, batched = chain.solve(*args, **kwargs), chain._solve_batched(*args, **kwargs)
        assert torch.equal(one[0], chain._solve_one(*args, **kwargs)[0])  # one CPU env takes pinocchio
        assert [x.shape for x in one] == [x.shape for x in batched]
        assert (one[0] - batched[0]).abs().max() < 1e-4  # rad
        assert (one[1] - batched[1]).abs().max() < 1e-5  # m
        assert (one[2] - batched[2]).abs().max() < 1e-5
        assert (one[3] - batched[3]).abs().max() < 1e-5 and (one[4] - batched[4]).abs().max() < 1e-4


def test_unreachable_targets_degrade_gracefully(env_factory):
    """A base target 3 m away: no NaN, joints inside their limits, the target is projected onto what the
    arm reaches (it does not wind up: it stays within the arm's ~1.2 m reach of its root), and info counts it.
    The env's lead bound (``max_base_lead``) is lifted here, as it would pull the target back before the IK."""
    env = env_factory("BlockInCupArm-v1", space="sym", **NO_RANDOMIZATION)
    env.reset(seed=0)
    u = env.unwrapped
    u.max_base_lead = (float("inf"), float("inf"))  # an instance attribute: this env only
    u._base_target["dominant"][0][:] += torch.tensor([3.0, 0.0, 0.0])
    counted = 0
    for _ in range(30):
        obs, _, _, _, info = env.step(torch.zeros(env.action_space.shape))
        counted += int(info["unreachable_base_targets"][0])
    del u.max_base_lead
    assert torch.isfinite(obs).all() and counted >= 1
    agent = u.dominant
    q = agent.robot.get_qpos()[0, agent.root_qpos_index]
    lower, upper = agent.chain.lower, agent.chain.upper
    assert ((q >= lower - 0.05) & (q <= upper + 0.05)).all()
    assert (u._base_target["dominant"][0] - agent.robot.pose.p).norm() < 1.3  # projected, not 3 m away
    assert (agent.robot.get_qvel()[:, agent.root_qpos_index].abs() < 2.0).all()  # the arm is calm


@pytest.mark.slow
def test_ability_fingers_follow_their_linkage(env_factory):
    env = env_factory("Pour-v1", space="sym", **NO_RANDOMIZATION)
    env.reset(seed=0)
    u = env.unwrapped
    hand = u.facilitating
    u._finger_target["facilitating"][:] = 0.0  # open the hand, the cup lifted away by the test below
    u._finger_target["facilitating"][0, hand.action_joint_names.index("index_q1")] = 0.8
    for _ in range(40):
        env.step(torch.zeros(env.action_space.shape))
    q = dict(zip(hand.hand_joint_names, hand.hand_qpos()[0].tolist(), strict=True))
    assert q["index_q2"] == pytest.approx(1.05851325 * q["index_q1"] + 0.72349796, abs=0.05)


def test_beans_are_counted_only_inside_the_facilitating_cup(env_factory):
    env = env_factory("Pour-v1", **NO_RANDOMIZATION)
    env.reset(seed=0)
    u = env.unwrapped
    for _ in range(10):
        _, _, _, _, info = env.step(torch.zeros(env.action_space.shape))
    assert info["beans_transferred"][0] == 0  # all start in the dominant cup ...
    inside = 0
    inv_p, inv_q = se3.pose_inv(u.cup_d.pose.p, u.cup_d.pose.q)
    for bean in u.beans:
        local = inv_p + se3.quaternion_apply(inv_q, bean.pose.p)
        inside += int(local[0, :2].norm() < u.cup_dims["dominant"]["inner_radius"])
    assert inside == len(u.beans)  # ... and stay there
    # the counter reads positions: beans put into the facilitating cup count, the others do not
    slots = u.bean_slots()[:5] * torch.tensor([2.0, 2.0, 1.0])  # the facilitating cup is wider
    from mani_skill.utils.structs.pose import Pose

    for bean, slot in zip(u.beans[:5], slots, strict=True):
        bean.set_pose(Pose.create_from_pq(u.cup_f.pose.p + se3.quaternion_apply(u.cup_f.pose.q, slot[None])))
    assert u.beans_in_facilitating_cup()[0] == 5
    # beans still in the small cup do not count when it is dipped into the big one
    u.cup_d.set_pose(u.cup_f.pose)
    for bean, slot in zip(u.beans[:5], u.bean_slots()[:5], strict=True):
        bean.set_pose(Pose.create_from_pq(u.cup_f.pose.p + se3.quaternion_apply(u.cup_f.pose.q, slot[None])))
    assert u.beans_in_facilitating_cup()[0] == 0


def _twist(env, torque, steps):
    """Apply a torque about the lid axis through a hook before every physics step."""
    u = env.unwrapped
    hook = u._before_simulation_step

    def push():
        hook()
        u.jar_articulation.set_qf(torch.full((1, 1), torque))

    u._before_simulation_step = push
    try:
        for _ in range(steps):
            _, _, _, _, info = env.step(torch.zeros(env.action_space.shape))
    finally:
        u._before_simulation_step = hook
    return info


def test_lid_angle_accumulates_past_a_turn(env_factory):
    env = env_factory("TwistLid-v1", **NO_RANDOMIZATION)
    env.reset(seed=0)
    info = _twist(env, 0.0, 30)
    assert abs(info["lid_turned"][0]) < 0.05 and not info["success"][0]  # left alone, the lid stays
    env.reset(seed=0)
    info = _twist(env, 0.02, 200)
    assert info["lid_turned"][0] > 3 * np.pi and info["success"][0]  # more than one and a half turns
    env.reset(seed=0)
    info = _twist(env, -0.02, 200)
    assert info["lid_turned"][0] < -np.pi and not info["success"][0]  # the closing direction never succeeds


def test_friction_is_drawn_per_episode(env_factory):
    """(One env per process on the CPU sim; each parallel env has its own materials on the GPU sim.)"""
    env = env_factory("TwistLid-v1")
    u = env.unwrapped
    low, high = FRICTION_RANGE
    drawn = []
    for seed in range(3):
        env.reset(seed=seed)
        mu = u._friction.friction[0].clone()
        assert ((mu >= low) & (mu <= high)).all()
        # the simulator's shapes carry the drawn values: objects and hands
        assert u.lid._objs[0].get_collision_shapes()[0].physical_material.static_friction == pytest.approx(mu[0].item())
        finger = u.dominant.robot.links_map["link_3.0_tip"]._objs[0].get_collision_shapes()[0]
        assert finger.physical_material.dynamic_friction == pytest.approx(mu[1].item())
        drawn.append(mu)
    assert not torch.allclose(drawn[0], drawn[1]) and not torch.allclose(drawn[1], drawn[2])
    env.reset(seed=0)
    assert torch.equal(u._friction.friction[0], drawn[0])  # seeded
    state = u.get_state_dict()  # the friction is part of the state
    env.reset(seed=1)
    u.set_state_dict(state)
    assert torch.equal(u._friction.friction[0], drawn[0])
    assert u.lid._objs[0].get_collision_shapes()[0].physical_material.static_friction == pytest.approx(
        drawn[0][0].item()
    )


def test_observation_noise_has_the_papers_scale(env_factory):
    env = env_factory(
        "BlockInCupArm-v1", obs_mode="state_dict", observation_noise=True, action_noise=False, randomize_friction=False
    )
    obs, _ = env.reset(seed=0)
    u = env.unwrapped
    joints, position, hand, turn = [], [], [], []
    for _ in range(40):
        truth = {name: component.observe() for name, component in u.observation_components().items()}
        obs = u.get_obs()["extra"]
        joints.append(obs["dominant_qpos"] - truth["dominant_qpos"])
        position.append(obs["dominant_object_in_P_f"][:, :3] - truth["dominant_object_in_P_f"][:, :3])
        hand.append(obs["dominant_base_in_P_f"][:, :3] - truth["dominant_base_in_P_f"][:, :3])
        turn.append(se3.rotation_error(obs["dominant_base_in_P_f"][:, 3:], truth["dominant_base_in_P_f"][:, 3:]))
        env.step(torch.zeros(env.action_space.shape))
    assert torch.cat(joints).std().item() == pytest.approx(OBSERVATION_NOISE["hand_joints"], rel=0.15)
    assert torch.cat(position).std().item() == pytest.approx(OBSERVATION_NOISE["object_position"], rel=0.25)
    assert torch.cat(hand).std().item() == pytest.approx(OBSERVATION_NOISE["hand_position"], rel=0.25)
    # N(0, 0.05) on each quaternion component turns the pose by ~0.1 rad on average
    assert 0.05 < torch.cat(turn).norm(dim=-1).mean().item() < 0.2
    clean = env_factory("BlockInCupArm-v1", obs_mode="state_dict", **NO_RANDOMIZATION)
    obs, _ = clean.reset(seed=0)
    assert torch.equal(
        obs["extra"]["dominant_qpos"], clean.unwrapped.observation_components()["dominant_qpos"].observe()
    )


def test_action_noise_moves_the_targets(env_factory):
    env = env_factory("TwistLid-v1", observation_noise=False, randomize_friction=False)
    env.reset(seed=0)
    u = env.unwrapped
    before = u._finger_target["dominant"].clone()
    env.step(torch.zeros(env.action_space.shape))
    change = (u._finger_target["dominant"] - before).abs()
    assert change.max() > 0.001  # a zero action still moved the targets: N(0, 0.1) x 0.1 rad
    assert torch.equal(u._prev_action, torch.zeros_like(u._prev_action))  # the policy's action, not the noise
