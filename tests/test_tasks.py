"""What is particular to each task: its objects behave physically and its success reads simulated state."""

import pytest
import sapien
import torch

from asymdex_ms.envs.relative_control import relative_pose
from asymdex_ms.geometry import se3


def _clear_the_hands(u):
    """Move both hand bases (and so the hands) 1 m up, out of the objects' way."""
    for role in ("dominant", "facilitating"):
        u._base_target[role][0][:, 2] += 1.0
    u.start_in_grasps(u.grasps)


def test_stack_cups_nest(env_factory):
    """Dropped over the big cup, the small one slides in to its bottom (concave collision) and that
    is a success; dropped beside it, it is not."""
    env = env_factory("Stack-v1")
    u = env.unwrapped
    for offset, nested in (([0.0, 0.0, 0.06], True), ([0.12, 0.0, 0.06], False)):
        env.reset(seed=0)
        _clear_the_hands(u)
        u.cup_f.set_pose(sapien.Pose([0.5, 0.0, 0.046]))
        u.cup_d.set_pose(sapien.Pose([0.5 + offset[0], offset[1], 0.046 + offset[2] + 0.01]))
        for obj in (u.cup_f, u.cup_d):
            obj.set_linear_velocity(torch.zeros(1, 3))
            obj.set_angular_velocity(torch.zeros(1, 3))
        for _ in range(60):
            env.step(torch.zeros(env.action_space.shape))
        info = u.evaluate()
        assert bool(info["success"]) == nested, (offset, info["cup_distance"])
        # Appendix C's reward, from the same simulated state (zero action: no action penalty)
        mouth = u.cup_f.pose.p + torch.tensor([0, 0, 0.045])  # the upright cup's rim centre
        expected = torch.exp(-(u.dominant.palm_link.pose.p - mouth).norm(dim=-1)) - 2 * info["cup_distance"]
        expected += 10 * nested
        zero = torch.zeros(env.action_space.shape)
        reward = u.compute_dense_reward(None, zero, info)
        assert torch.allclose(reward, expected, atol=1e-3)
        assert torch.allclose(u.compute_normalized_dense_reward(None, zero, info), reward / 11)


def _hold_still_then_push(env, push, steps: int = 30, stop_at_success: bool = True) -> dict:
    """Reset, hold the object still for 0.5 s (its joint must stay seated), then call ``push``
    before every physics substep for ``steps`` control steps, stopping at success as an episode would
    unless told not to."""
    u = env.unwrapped
    zero = torch.zeros(env.action_space.shape)
    env.reset(seed=0)
    for _ in range(30):
        env.step(zero)
    assert u.facilitating_object.articulation.qpos.abs().max() < 1e-3
    u._before_simulation_step = push
    try:
        for _ in range(steps):
            env.step(zero)
            info = u.evaluate()
            if info["success"] and stop_at_success:
                break
    finally:
        del u._before_simulation_step
    assert not info["fail"]  # the object is still in the hand
    return info


def test_bottle_cap_comes_off_only_when_pulled(env_factory):
    """Pulled along the bottle axis, the cap stays below the detent's 1 N and comes off above it; pulled off by a
    force and not by the dominant fingers, it is no success."""
    env = env_factory("BottleCap-v1")
    u = env.unwrapped
    for pull, comes_off in ((0.5, False), (3.0, True)):

        def pull_cap(force=pull):
            axis = se3.quaternion_apply(u.bottle.pose.q, torch.tensor([[0.0, 0.0, 1.0]]))[0]
            u.cap._objs[0].add_force_torque((force * axis).numpy(), [0.0, 0.0, 0.0])

        info = _hold_still_then_push(env, pull_cap)
        assert bool(info["cap_off_seat"] >= u.success_distance) == comes_off, (pull, info["cap_off_seat"])
        assert not info["success"] and not info["cap_held"]


def _press_rocker(u, force: float):
    """A push of ``force`` N on the rocker's raised (+x) end, into the housing (-z), for one physics substep."""
    pose = u.button.pose
    end = pose.p + se3.quaternion_apply(pose.q, torch.tensor([[u.rocker_half_size[0], 0.0, 0.0]]))
    inward = se3.quaternion_apply(u.switch.pose.q, torch.tensor([[0.0, 0.0, -1.0]]))
    u.button._objs[0].add_force_at_point((force * inward)[0].numpy(), end[0].numpy())


def test_switch_button_turns_only_when_pressed(env_factory):
    """Pressed on its raised end, the rocker stays below the detent's torque and turns past the
    success angle above it."""
    env = env_factory("Switch-v1")
    u = env.unwrapped
    for push, turns in ((0.2, False), (2.0, True)):
        info = _hold_still_then_push(env, lambda force=push: _press_rocker(u, force))
        assert bool(info["success"]) == turns, (push, info["button_angle"])


def test_switch_press_counts_only_while_the_facilitating_hand_holds_the_switch(env_factory):
    """The rocker pressed over on a switch that slides out of the opened facilitating hand is no success: the sym
    policies' "successes" of the Switch-v1 learning check were mostly such presses (docs/results/learning.md)."""
    env = env_factory("Switch-v1")
    u = env.unwrapped

    def open_the_hand_and_press():
        u._finger_target["facilitating"][:] = 0.0  # the open hand
        _press_rocker(u, 2.0)

    info = _hold_still_then_push(env, open_the_hand_and_press, steps=10, stop_at_success=False)
    assert info["button_angle"] >= u.success_angle and info["switch_slip"] >= u.held_slip, info
    assert not info["success"]


def test_switch_grasp_holds_a_press_far_above_the_detent(env_factory):
    """The facilitating grasp keeps the switch within 1 cm of its place in the hand under a 16 N press on the rocker
    for 1 s, 29x the 0.55 N that turns it (measured: 0.4 cm at 16 N, 0.8 cm at 32 N), so a press drops the switch
    only when it is far harder than the task needs."""
    env = env_factory("Switch-v1")
    u = env.unwrapped
    held = []  # the switch's position in the facilitating hand's base frame, at every pushed substep

    def press_and_record():
        base = u.facilitating.base_link.pose
        held.append(relative_pose(base.p, base.q, u.switch.pose.p, u.switch.pose.q)[0][0])
        _press_rocker(u, 16.0)

    info = _hold_still_then_push(env, press_and_record, steps=60, stop_at_success=False)
    assert info["success"]  # the press reached the rocker
    drift = (torch.stack(held) - held[0]).norm(dim=-1).max().item()
    assert drift < 0.01, drift


def test_block_in_cup_cup_stands_upright_in_the_hand(env_factory):
    """The facilitating hand starts turned so that its grasp holds the cup upright (it was 18.6 deg off)."""
    env = env_factory("BlockInCup-v1")
    u = env.unwrapped
    for seed in (0, 1):
        env.reset(seed=seed)
        for _ in range(60):
            env.step(torch.zeros(env.action_space.shape))
        axis = se3.quaternion_apply(u.facilitating_object.pose.q, torch.tensor([[0.0, 0.0, 1.0]]))[0]
        assert torch.rad2deg(torch.acos(axis[2].clamp(-1, 1))) < 5.0


@pytest.mark.slow
def test_block_in_cup_block_grasp_carries_the_block_at_full_speed(env_factory):
    """Shaken at alpha 1 (the dominant base at full speed, 10 steps each way along and about each axis), the block
    stays in the hand: the squeezing grasp. The grasp it replaced lost the block on seeds 0 and 1."""
    env = env_factory("BlockInCup-v1", space="asymdex", alpha=1.0)
    u = env.unwrapped
    fingers = env.action_space.shape[-1] - 6
    for seed in (0, 1):
        env.reset(seed=seed)
        for _ in range(10):  # settled
            env.step(torch.zeros(env.action_space.shape))
        in_hand = lambda: se3.quaternion_apply(  # noqa: E731
            se3.quaternion_invert(u.dominant.base_link.pose.q), u.block.pose.p - u.dominant.base_link.pose.p
        )
        start = in_hand()
        for axis in range(6):
            for sign in (1.0, -1.0, 1.0, -1.0):
                action = torch.zeros(env.action_space.shape)
                action[:, fingers + axis] = sign
                for _ in range(10):
                    env.step(action)
        assert (in_hand() - start).norm() < 0.005
