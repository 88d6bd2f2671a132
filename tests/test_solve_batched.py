"""``asymdex_ms.solve``'s batches: the per-env bookkeeping (first end, first success, the last batch's share) on
made-up arrays of 4 envs, the whole loop at 4 envs on a stand-in env (the CPU sim holds one env), and on the CPU
sim at one env the same loop's seeds, results and recorded trajectories, which ManiSkill's replay tool replays."""

import dataclasses
import json

import gymnasium as gym
import h5py
import numpy as np
import pytest
import torch
from mani_skill.trajectory import replay_trajectory

from asymdex_ms import solve
from asymdex_ms.solutions import SOLUTIONS


def test_a_batch_count_and_its_seeds():
    assert solve.batch_sizes(10, 4) == [4, 4, 2]
    assert solve.batch_sizes(8, 4) == [4, 4]
    assert solve.batch_sizes(3, 5) == [3]
    assert solve.batch_sizes(3, 1) == [1, 1, 1]
    assert solve.batch_seeds(7, 0, 4) == [7, 8, 9, 10]
    assert solve.batch_seeds(7, 2, 4) == [15, 16, 17, 18]
    assert solve.batch_seeds(0, 3, 1) == [3]


def test_an_env_result_is_its_first_end():
    """4 envs over 4 steps: env 0 succeeds (and ends) at step 2, then fails on; env 1 is truncated at step 4
    without a success; env 2 succeeds at step 3 without ending there, and ends unsuccessful at step 4; env 3 fails
    at step 1 and succeeds only after."""
    done = [[0, 0, 0, 1], [1, 0, 0, 1], [1, 0, 0, 1], [1, 1, 1, 1]]
    success = [[0, 0, 0, 0], [1, 0, 0, 0], [0, 0, 1, 1], [0, 0, 0, 1]]
    outcomes, ends = solve.Outcomes.start(4), []
    for t in range(4):
        outcomes, ended = solve.note_step(
            outcomes, np.array(done[t], dtype=bool), np.array(success[t], dtype=bool), np.full(4, t + 1)
        )
        ends.append(ended.tolist())
    assert ends == [[False, False, False, True], [True, False, False, False], [False] * 4, [False, True, True, False]]
    assert outcomes.ended.all()
    assert outcomes.end_step.tolist() == [2, 4, 4, 1]
    assert outcomes.success.tolist() == [True, False, False, False]
    assert outcomes.success_step.tolist() == [2, -1, 3, -1]


def test_note_step_takes_the_sims_tensors():
    """The sim gives (num_envs,) tensors; one env's as well as several."""
    outcomes, ended = solve.note_step(
        solve.Outcomes.start(1), torch.tensor([True]), torch.tensor([True]), torch.tensor([7], dtype=torch.int32)
    )
    assert ended.tolist() == [True] and outcomes.end_step.tolist() == [7] and outcomes.success.tolist() == [True]


class _BatchEnv(gym.Env):
    """A stand-in for a batched ManiSkill env: the env reset with seed s ends at step s % 3 + 1, a success when s is
    even (terminated), else truncated; it steps on after its end, an odd seed's env then succeeding (which must not
    count). Its state (what RecordEpisode records) is each env's step count since its reset."""

    max_episode_steps = 5
    control_mode = "stand-in"
    gpu_sim_enabled = False

    def __init__(self, num_envs, **kwargs):
        self.num_envs, self.kwargs, self.resets, self.closed = num_envs, kwargs, [], False
        self.single_action_space = gym.spaces.Box(-1, 1, (1,))

    def reset(self, seed=None, options=None):
        self.resets.append(seed)
        self._episode_seed = np.array(seed).reshape(-1)
        self.seeds, self.t = self._episode_seed, 0
        return self.get_state_dict()["actors"]["steps"], dict(reconfigure=False)

    def get_state_dict(self):
        return dict(actors=dict(steps=torch.full((self.num_envs, 1), float(self.t))))

    def step(self, action):
        assert action.shape == (self.num_envs, 1)
        self.t += 1
        end, even = self.seeds % 3 + 1, self.seeds % 2 == 0
        success = (even & (self.t >= end)) | (~even & (self.t > end))
        terminated = torch.tensor((self.t >= end) & even)
        truncated = torch.tensor((self.t >= end) & ~even)
        info = dict(success=torch.tensor(success), elapsed_steps=torch.full((self.num_envs,), self.t))
        return self.get_state_dict()["actors"]["steps"], torch.zeros(self.num_envs), terminated, truncated, info

    def close(self):
        self.closed = True


class _Solution:
    def __init__(self, env):
        self.resets = 0

    def reset(self, env):
        self.resets += 1

    def act(self, env):
        return torch.zeros(env.num_envs, 1)


def test_the_loop_runs_batches_of_4_envs_and_counts_the_last_one_partly(monkeypatch, capsys):
    """10 episodes in batches of 4 on the "GPU sim" (a stand-in env): 3 batches, seeds 5 + 4k + i, the last batch's
    envs 2 and 3 not counted; each episode's result is its first end's."""
    made = []
    monkeypatch.setattr(solve.torch.cuda, "is_available", lambda: True)
    monkeypatch.setitem(solve.SOLUTIONS, "Batch-v1", _Solution)
    monkeypatch.setattr(solve.gym, "make", lambda env_id, **kw: made.append(_BatchEnv(**kw)) or made[-1])
    result = solve.main(solve.Args(env_id="Batch-v1", episodes=10, seed=5, num_envs=4, sim_backend="gpu"))
    (env,) = made
    assert env.kwargs["sim_backend"] == "physx_cuda" and env.closed
    assert env.resets == [[5, 6, 7, 8], [9, 10, 11, 12], [13, 14, 15, 16]]
    seeds = list(range(5, 15))
    assert result["seeds"] == seeds and result["num_envs"] == 4 and result["episodes"] == 10
    assert [r["seed"] for r in result["results"]] == seeds
    assert [r["steps"] for r in result["results"]] == [s % 3 + 1 for s in seeds]
    assert [r["success"] for r in result["results"]] == [s % 2 == 0 for s in seeds]
    assert [r["first_success_step"] for r in result["results"]] == [s % 3 + 1 if s % 2 == 0 else None for s in seeds]
    assert result["successes"] == 5 and result["steps_to_success"] == [s % 3 + 1 for s in seeds if s % 2 == 0]
    assert result["demos_per_minute"] == pytest.approx(60 * 5 / result["seconds"])
    lines = capsys.readouterr().out.splitlines()
    assert lines[:10] == [
        f"episode {j} (seed {s}): {'success' if s % 2 == 0 else 'failure'} after {s % 3 + 1} steps"
        for j, s in enumerate(seeds)
    ]
    assert lines[-2].startswith("demos per minute ") and lines[-1] == "success rate 0.50 (5/10)"


def test_each_env_of_a_batch_is_recorded_up_to_its_first_end(monkeypatch, tmp_path):
    """RecordEpisode on the 4-env stand-in, 6 episodes with --save-failed: each env's trajectory is flushed as it
    ends (so the file is in order of ends within a batch), holds its steps from its batch's reset to its first end,
    and the second batch's trajectories start at its reset; the 2 envs the last batch does not count are not saved."""
    monkeypatch.setattr(solve.torch.cuda, "is_available", lambda: True)
    monkeypatch.setitem(solve.SOLUTIONS, "Batch-v1", _Solution)
    monkeypatch.setattr(solve.gym, "make", lambda env_id, **kw: _BatchEnv(**kw))
    args = solve.Args(env_id="Batch-v1", episodes=6, seed=5, num_envs=4, sim_backend="gpu", record_dir=tmp_path)
    result = solve.main(dataclasses.replace(args, save_failed=True))
    episodes = json.loads((tmp_path / "Batch-v1.json").read_text())["episodes"]
    order = [6, 7, 5, 8, 9, 10]  # the seeds by end: 6 at step 1, 7 at 2, 5 and 8 at 3; then 9 at 1, 10 at 2
    assert [e["episode_seed"] for e in episodes] == order and result["saved"] == 6
    assert [e["elapsed_steps"] for e in episodes] == [s % 3 + 1 for s in order]
    assert [e["success"] for e in episodes] == [s % 2 == 0 for s in order]
    assert [r["trajectory"] for r in result["results"]] == [f"traj_{order.index(s)}" for s in range(5, 11)]
    with h5py.File(tmp_path / "Batch-v1.h5", "r") as f:
        for i, s in enumerate(order):
            traj = f[f"traj_{i}"]
            assert traj["env_states/actors/steps"][:, 0].tolist() == list(range(s % 3 + 2))
            assert len(traj["actions"]) == s % 3 + 1 and traj["success"][-1] == (s % 2 == 0)
            assert (traj["terminated"][-1] or traj["truncated"][-1]) and not traj["success"][:-1].any()
    result = solve.main(dataclasses.replace(args, record_dir=tmp_path / "successes"))
    episodes = json.loads((tmp_path / "successes" / "Batch-v1.json").read_text())["episodes"]
    assert [e["episode_seed"] for e in episodes] == [6, 8, 10] and result["saved"] == 3


def test_one_env_runs_through_the_same_loop_and_reports_its_seeds(capsys):
    result = solve.main(solve.Args(env_id="Switch-v1", episodes=2, seed=3))
    assert result["seeds"] == [3, 4] and result["num_envs"] == 1 and result["sim_backend"] == "cpu"
    assert [r["seed"] for r in result["results"]] == [3, 4] and result["successes"] == 2
    assert [r["first_success_step"] for r in result["results"]] == result["steps_to_success"]
    lines = capsys.readouterr().out.splitlines()
    assert [line.split(":")[0] for line in lines[:2]] == ["episode 0 (seed 3)", "episode 1 (seed 4)"]
    assert (
        lines[-2] == f"demos per minute {result['demos_per_minute']:.1f} (2 in {result['seconds']:.1f} s, 1 envs, cpu)"
    )
    assert lines[-1] == "success rate 1.00 (2/2)"


@pytest.mark.slow
def test_recorded_episodes_end_at_their_first_end_and_replay(tmp_path):
    """The trajectories hold each episode up to its end, with the seeds and steps reported, and replay with their
    success from the seed alone and along the recorded states."""
    result = solve.main(solve.Args(env_id="Switch-v1", episodes=2, seed=3, record_dir=tmp_path))
    trajectory = tmp_path / "Switch-v1.h5"
    episodes = json.loads(trajectory.with_suffix(".json").read_text())["episodes"]
    assert [e["episode_seed"] for e in episodes] == result["seeds"] == [3, 4]
    assert [e["elapsed_steps"] for e in episodes] == [r["steps"] for r in result["results"]]
    assert [r["trajectory"] for r in result["results"]] == ["traj_0", "traj_1"] and result["saved"] == 2
    with h5py.File(trajectory, "r") as f:
        for r in result["results"]:
            traj = f[r["trajectory"]]
            assert len(traj["actions"]) == r["steps"] and traj["success"][-1] and traj["terminated"][-1]
    for by_states in (True, False):
        replay_trajectory.main(
            replay_trajectory.Args(traj_path=str(trajectory), save_traj=True, use_env_states=by_states)
        )
        with h5py.File(tmp_path / "Switch-v1.state.pd_joint_pos.physx_cpu.h5", "r") as f:
            assert sorted(f.keys()) == ["traj_0", "traj_1"] and all(f[k]["success"][-1] for k in f)


_SWITCH = SOLUTIONS["Switch-v1"]


class _Idle:
    """A solution that does nothing: the episode is truncated, a failure."""

    def __init__(self, env):
        self.inner = _SWITCH(env)

    def reset(self, env):
        self.inner.reset(env)

    def act(self, env):
        return torch.zeros_like(self.inner.act(env))


def test_failed_episodes_are_recorded_only_with_save_failed(tmp_path, monkeypatch):
    monkeypatch.setitem(solve.SOLUTIONS, "Switch-v1", _Idle)
    result = solve.main(solve.Args(env_id="Switch-v1", episodes=1, seed=0, record_dir=tmp_path / "kept"))
    assert result["successes"] == 0 and result["saved"] == 0 and result["results"][0]["trajectory"] is None
    assert json.loads((tmp_path / "kept" / "Switch-v1.json").read_text())["episodes"] == []
    result = solve.main(solve.Args(env_id="Switch-v1", episodes=1, seed=0, record_dir=tmp_path, save_failed=True))
    (episode,) = json.loads((tmp_path / "Switch-v1.json").read_text())["episodes"]
    assert episode["episode_seed"] == 0 and not episode["success"]
    assert episode["elapsed_steps"] == result["results"][0]["steps"] == 125  # truncated at max_episode_steps
    with h5py.File(tmp_path / "Switch-v1.h5", "r") as f:
        assert f["traj_0"]["truncated"][-1] and not f["traj_0"]["success"][-1]


@pytest.mark.parametrize(
    "argv, message",
    [
        (
            ["--sim-backend", "gpu"],
            "--sim-backend gpu needs CUDA, and torch finds no CUDA device here: use --sim-backend cpu",
        ),
        (["--num-envs", "2"], "the CPU sim runs one env: --num-envs 2 needs --sim-backend gpu"),
        (["--num-envs", "0"], "--num-envs must be at least 1, got 0"),
        (["--episodes", "0", "--num-envs", "4", "--sim-backend", "gpu"], "--episodes must be at least 1, got 0"),
    ],
)
def test_batch_user_errors_are_one_line_before_anything_is_made(capsys, monkeypatch, tmp_path, argv, message):
    monkeypatch.setattr(solve.torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(solve.gym, "make", lambda *a, **kw: pytest.fail("an env was made"))
    with pytest.raises(SystemExit) as stopped:
        solve.cli_main(argv + ["--record-dir", str(tmp_path / "demos")])
    err = capsys.readouterr().err.strip().splitlines()
    assert stopped.value.code == 2 and err == [f"python -m asymdex_ms.solve: error: {message}"]
    assert not (tmp_path / "demos").exists()


def test_the_sim_backends_are_ppos_names():
    from typing import get_args

    from asymdex_ms import ppo

    assert set(solve.SIM_BACKENDS) < set(get_args(ppo.Args.__annotations__["sim_backend"]))
    assert get_args(solve.Args.__annotations__["sim_backend"]) == solve.SIM_BACKENDS
