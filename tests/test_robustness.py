"""Bad input raises a clear ValueError and leaves the env as it was; the env's state and noise are exact."""

import numpy as np
import pytest
import torch
from conftest import NO_RANDOMIZATION, make
from mani_skill.utils import common

from asymdex_ms import ppo


def _same_state(a: dict, b: dict) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same_state(a[k], b[k]) for k in a)
    return torch.equal(a, b)


@pytest.fixture(scope="module")
def env():
    env = make("BlockInCup-v1", space="asymdex")
    yield env
    env.close()


@pytest.mark.parametrize(
    "action",
    [np.zeros((2, 26)), np.zeros(()), 3.0, np.zeros((1, 1, 26)), np.zeros(25), "abc"],
    ids=["batch-of-2", "0-d", "scalar", "(1,1,26)", "25", "text"],
)
def test_a_bad_action_raises_and_changes_nothing(env, action):
    env.reset(seed=0)
    env.step(torch.full((1, 26), 0.2))
    before = env.unwrapped.get_state_dict()
    with pytest.raises(ValueError, match=r"\(1, 26\)"):
        env.step(action)
    assert _same_state(env.unwrapped.get_state_dict(), before)
    obs, *_ = env.step(torch.zeros(1, 26))  # still usable
    assert obs.shape == (1, 88) and torch.isfinite(obs).all()
    env.reset()


def test_an_action_with_grad_is_used_detached():
    a, b = make(**NO_RANDOMIZATION), make(**NO_RANDOMIZATION)
    a.reset(seed=1)
    b.reset(seed=1)
    action = torch.full((1, 26), 0.3, requires_grad=True)
    obs_a, *_ = a.step(action * 1.0)  # part of a graph
    obs_b, *_ = b.step(torch.full((1, 26), 0.3))
    assert torch.equal(obs_a, obs_b) and not obs_a.requires_grad
    a.step(torch.zeros(1, 26))
    a.reset(seed=2)  # every later step and reset works
    a.close()
    b.close()


def test_step_without_action_moves_time_on(env):
    env.reset(seed=0)
    env.step(torch.full((1, 26), 0.5))
    obs, reward, terminated, truncated, info = env.step(None)
    assert torch.isfinite(obs).all() and torch.isfinite(reward).all()
    assert info["elapsed_steps"].item() == 2
    assert torch.equal(env.unwrapped._prev_action, torch.zeros(1, 26))  # no action was taken
    env.step(torch.zeros(1, 26))


def test_partial_reset_with_no_env_raises_before_anything_moves(env):
    env.reset(seed=0)
    env.step(torch.full((1, 26), 0.5))
    before = env.unwrapped.get_state_dict()
    for bad in ([], [1], [0.5]):
        with pytest.raises(ValueError, match="env_idx"):
            env.reset(options={"env_idx": bad})
        assert _same_state(env.unwrapped.get_state_dict(), before)
    env.reset(options={"env_idx": [0]})


@pytest.mark.parametrize(
    "source, message",
    [
        (dict(space="sym"), "prev_action has shape"),  # another space
        (dict(env_id="Stack-v1"), "does not fit"),  # another task
        ("nan", "NaN"),
    ],
)
def test_set_state_dict_checks_the_whole_state_before_writing(env, source, message):
    env.reset(seed=0)
    if source == "nan":
        state = common.to_numpy(env.unwrapped.get_state_dict())
        state = {k: ({kk: vv.copy() for kk, vv in v.items()} if isinstance(v, dict) else v) for k, v in state.items()}
        state["task"]["prev_action"][:] = 0.25  # written late: must not be written at all
        state["actors"]["block"][0, 0] = np.nan
    else:
        other = make(**source)
        other.reset(seed=5)
        state = other.unwrapped.get_state_dict()
        other.close()
    env.step(torch.full((1, 26), 0.5))
    before = env.unwrapped.get_state_dict()
    with pytest.raises(ValueError, match=message):
        env.unwrapped.set_state_dict(state)
    assert _same_state(env.unwrapped.get_state_dict(), before)


def test_set_state_dict_takes_numpy_as_trajectory_files_hold(env):
    env.reset(seed=0)
    env.step(torch.full((1, 26), 0.5))
    state = {k: v for k, v in common.to_numpy(env.unwrapped.get_state_dict()).items()}
    state = {
        k: ({kk: vv.copy() for kk, vv in v.items()} if isinstance(v, dict) else v.copy()) for k, v in state.items()
    }
    obs = env.unwrapped.get_obs()
    env.step(torch.full((1, 26), -0.5))
    env.unwrapped.set_state_dict(state)
    assert torch.allclose(env.unwrapped.get_obs(), obs, atol=1e-5)


def test_a_flat_state_sets_the_simulation(env):
    """ManiSkill's set_state (a flat vector, as in reset_to_env_states) rebuilds the simulation part only."""
    env.reset(seed=0)
    env.step(torch.full((1, 26), 0.5))
    flat, block = env.unwrapped.get_state(), env.unwrapped.block.pose.p.clone()
    env.step(torch.full((1, 26), -0.5))
    env.unwrapped.set_state(flat)
    assert torch.allclose(env.unwrapped.block.pose.p, block, atol=1e-6)
    env.reset(options={"reset_to_env_states": {"env_states": flat}})
    assert torch.allclose(env.unwrapped.block.pose.p, block, atol=1e-6)


def test_boolean_kwargs_from_strings():
    assert make(observation_noise="False").unwrapped.observation_noise is False
    twist = make(env_id="TwistLid-v1", action_noise="0", randomize_friction="no").unwrapped
    assert twist.action_noise is False and twist.randomize_friction is False
    assert make(observation_noise="true").unwrapped.observation_noise is True
    with pytest.raises(ValueError, match="observation_noise must be true or false"):
        make(observation_noise="maybe")
    # the trainer's --env-kwargs observation_noise False
    kwargs = ppo.make_env_kwargs(ppo.Args(env_kwargs=dict(observation_noise="False", max_episode_steps="20")))
    assert kwargs["observation_noise"] is False and kwargs["max_episode_steps"] == 20


@pytest.mark.parametrize("name", ["evaluate", "_prev_action", "button_joint", "prev_action", "friction"])
def test_an_episode_buffer_that_would_overwrite_something_is_refused(name):
    from asymdex_ms.envs.episode import Buffer
    from asymdex_ms.envs.tasks.switch import SwitchEnv

    class Clashing(SwitchEnv):
        episode_buffers = {name: Buffer()}
        grasp_name = "switch"  # Switch-v1's stored grasps

    with pytest.raises(ValueError, match=f"episode_buffers \\['{name}'\\] clash"):
        Clashing()


def test_unsupported_robots_and_the_control_mode():
    with pytest.raises(ValueError, match="valid: \\[\\('shadow_hand_right', 'shadow_hand_left'\\)\\]"):
        make(robot_uids="panda")
    assert make().unwrapped.control_mode == "pd_joint_pos"  # one string, as ManiSkill's tools expect


def test_observation_noise_is_drawn_once_per_step_and_saved():
    env = make("BlockInCupArm-v1", space="rel")  # observation noise on by default
    u = env.unwrapped
    env.reset(seed=0)
    env.step(torch.full(env.action_space.shape, 0.2))
    first = u.get_obs()
    assert torch.equal(u.get_obs(), first)  # a second read of the same step
    state = u.get_state_dict()
    env.step(torch.zeros(env.action_space.shape))
    assert not torch.equal(u.get_obs(), first)
    u.set_state_dict(state)
    assert torch.allclose(u.get_obs(), first, atol=1e-5)  # the state holds the step's noise
    env.close()


def test_each_component_gets_the_noise_of_its_kind():
    """Joints and hand poses (position and orientation) are noised, object poses in position only, velocities not."""
    env = make("BlockInCup-v1", space="rel", observation_noise=True)
    u = env.unwrapped
    env.reset(seed=0)
    kinds = {}
    for name, component in u._observers.items():
        diff = u.observed(name) - component.observe()
        kinds[name] = (bool(diff[:, :3].abs().max() > 1e-4), bool(diff[:, 3:].abs().max() > 1e-4))
    env.close()
    assert kinds["dominant_qpos"] == kinds["facilitating_qpos"] == (True, True)
    assert kinds["dominant_qvel"] == kinds["facilitating_qvel"] == (False, False)
    assert kinds["dominant_base_in_P_f"] == (True, True)
    assert kinds["dominant_object_in_P_f"] == (True, False)
    assert kinds["facilitating_object_in_facilitating_base"] == (True, False)  # once read as a hand pose
