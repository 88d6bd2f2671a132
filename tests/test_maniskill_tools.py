"""ManiSkill's own recording, replay and wrappers on our envs."""

import importlib.metadata
import json

import gymnasium as gym
import h5py
import imageio.v3 as iio
import numpy as np
import pytest
import torch
from conftest import ALL_TASKS, make
from mani_skill.trajectory import replay_trajectory
from mani_skill.utils.wrappers import CPUGymWrapper, FlattenRGBDObservationWrapper, RecordEpisode
from mani_skill.vector.wrappers.gymnasium import ManiSkillVectorEnv


def _record(tmp_path, env_id, steps=6, seed=3):
    """One episode of random actions in a fresh env, saved by ManiSkill's RecordEpisode (.h5 + .json)."""
    env = RecordEpisode(
        make(env_id, obs_mode="state"), str(tmp_path), trajectory_name="demo", save_video=False, save_on_reset=False
    )
    env.reset(seed=seed)
    g = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        env.step(torch.rand(env.action_space.shape, generator=g) * 2 - 1)
    env.flush_trajectory()
    env.close()
    return tmp_path / "demo.h5"


def _states(path):
    with h5py.File(path, "r") as f:
        group = f["traj_0"]["env_states"]
        return {k: np.asarray(v) for k, v in _flat(group).items()}


def _flat(group, prefix=""):
    out = {}
    for key, value in group.items():
        if isinstance(value, h5py.Group):
            out.update(_flat(value, f"{prefix}{key}/"))
        else:
            out[prefix + key] = value
    return out


@pytest.mark.parametrize("env_id", ALL_TASKS)
@pytest.mark.slow
def test_replay_trajectory_by_env_states_and_by_actions(tmp_path, env_id):
    recorded = _record(tmp_path, env_id)
    meta = json.loads(recorded.with_suffix(".json").read_text())
    assert meta["episodes"][0]["control_mode"] == "pd_joint_pos"  # a string, not the agents' dict
    original = _states(recorded)
    for by_states in (True, False):
        replay_trajectory.main(
            replay_trajectory.Args(
                traj_path=str(recorded), save_traj=True, allow_failure=True, use_env_states=by_states
            )
        )
        out = tmp_path / "demo.state.pd_joint_pos.physx_cpu.h5"
        replayed = _states(out)
        assert set(replayed) == set(original)
        for key, value in original.items():
            assert replayed[key].shape == value.shape, key
            if not by_states:  # a fresh env with the episode's seed repeats the recording bit for bit
                assert np.array_equal(replayed[key], value), key
            elif key.startswith("actors"):
                # set to each recorded state, then stepped: the objects stay within PhysX's contact warm start
                # of the recording (measured <= 1.3 mm); ManiSkill's replay overwrites the first saved state
                assert np.abs(replayed[key][1:, :3] - value[1:, :3]).max() < 5e-3, key


def test_record_episode_with_info_on_video(tmp_path):
    # mani-skill 3.0.1 calls float() on size-1 arrays there, which numpy 2.4 refuses: the package holds numpy below it
    numpy_pin = next(r for r in importlib.metadata.requires("asymdex_ms") if r.startswith("numpy"))
    assert "<2.4" in numpy_pin and tuple(int(v) for v in np.__version__.split(".")[:2]) < (2, 4)
    env = RecordEpisode(
        make("BottleCap-v1", render_mode="rgb_array"),
        str(tmp_path),
        save_trajectory=False,
        info_on_video=True,
        video_fps=30,
    )
    env.reset(seed=0)
    for _ in range(4):
        env.step(torch.zeros(env.action_space.shape))
    env.close()
    videos = list(tmp_path.glob("*.mp4"))
    assert len(videos) == 1
    frames = iio.imread(videos[0])
    assert len(frames) == 5 and frames.std() > 5


def test_common_wrappers():
    # the action is one flat Box already, so FlattenActionSpaceWrapper (for dict action spaces) is not needed
    env = make("Switch-v1", obs_mode="rgb")
    assert isinstance(env.action_space, gym.spaces.Box)
    flat = FlattenRGBDObservationWrapper(env, rgb=True, depth=False, state=True)
    obs, _ = flat.reset(seed=0)
    assert obs["rgb"].shape == (1, 128, 128, 3) and obs["state"].shape == (1, 88)
    flat.close()
    cpu = CPUGymWrapper(make("Switch-v1", obs_mode="state"))
    obs, _ = cpu.reset(seed=0)
    obs, reward, terminated, truncated, info = cpu.step(np.zeros(26, dtype=np.float32))
    assert obs.shape == (88,) and isinstance(reward, float) and isinstance(terminated, bool)
    cpu.close()
    vector = ManiSkillVectorEnv(make("Switch-v1", obs_mode="state"), 1, auto_reset=True)
    obs, _ = vector.reset(seed=0)
    obs, *_ = vector.step(torch.zeros(1, 26))
    assert obs.shape == (1, 88) and torch.isfinite(obs).all()
    vector.close()
