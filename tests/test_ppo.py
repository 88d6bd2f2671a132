"""The PPO trainer: its pieces against references, resume equivalence, learning, and every space."""
import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from asymdex_ms import ppo
from conftest import ALL_TASKS

TOY = "toy_env:PointReach-v0"


def test_gae_matches_a_hand_computed_reference():
    gamma, lam = 0.9, 0.8
    rewards = torch.tensor([[1.0], [2.0], [3.0], [4.0]])
    values = torch.tensor([[0.5], [1.0], [1.5], [2.0]])
    next_values = torch.tensor([[1.0], [7.0], [9.0], [3.0]])  # after step 1: the final state of a time-out
    terminated = torch.tensor([[0.0], [0.0], [1.0], [0.0]])  # step 2 ends its episode for real
    ended = torch.tensor([[0.0], [1.0], [1.0], [0.0]])  # step 1 (time limit) and step 2 end episodes
    adv, ret = ppo.compute_gae(rewards, values, terminated, ended, next_values, gamma, lam)
    d3 = 4.0 + 0.9 * 3.0 - 2.0  # bootstrap from the value after the last step
    d2 = 3.0 - 1.5  # terminated: no bootstrap
    d1 = 2.0 + 0.9 * 7.0 - 1.0  # truncated: bootstrap from its final state, but no trace from step 2
    d0 = 1.0 + 0.9 * 1.0 - 0.5
    expected = torch.tensor([[d0 + gamma * lam * d1], [d1], [d2], [d3]])
    assert torch.allclose(adv, expected)
    assert torch.allclose(ret, expected + values)


def test_a_fresh_run_never_overwrites_an_old_one(tmp_path):
    (tmp_path / "taken" / "checkpoints").mkdir(parents=True)
    (tmp_path / "taken" / "checkpoints" / "latest.pt").write_bytes(b"old run")
    with pytest.raises(ValueError, match="--resume"):
        ppo.train(_toy_args(tmp_path, exp_name="taken"))
    assert (tmp_path / "taken" / "checkpoints" / "latest.pt").read_bytes() == b"old run"


def test_adaptive_learning_rate_rule():
    assert ppo.adapt_learning_rate(1e-3, 0.05, 0.016) == pytest.approx(1e-3 / 1.5)  # KL too high
    assert ppo.adapt_learning_rate(1e-3, 0.001, 0.016) == pytest.approx(1.5e-3)  # KL too low
    assert ppo.adapt_learning_rate(1e-3, 0.016, 0.016) == 1e-3  # in the band
    assert ppo.adapt_learning_rate(1e-6, 1.0, 0.016) == 1e-6  # floor
    assert ppo.adapt_learning_rate(1e-2, 0.0, 0.016) == 1e-2  # ceiling
    assert ppo.adapt_learning_rate(1e-3, 1.0, 0.0) == 1e-3  # disabled


def test_normalizer_statistics():
    torch.manual_seed(0)
    rms = ppo.RunningMeanStd(3)
    data = torch.randn(1000, 3) * torch.tensor([1.0, 2.0, 0.5]) + torch.tensor([3.0, -1.0, 0.0])
    for chunk in data.split(137):
        rms.update(chunk)
    assert torch.allclose(rms.mean, data.mean(0), atol=1e-3)
    assert torch.allclose(rms.var, data.var(0, unbiased=False), rtol=1e-3)
    z = rms(data)
    assert torch.allclose(z.mean(0), torch.zeros(3), atol=1e-2) and torch.allclose(z.std(0), torch.ones(3), atol=1e-2)


def _toy_args(tmp_path, **kw):
    defaults = dict(
        env_id=TOY, runs_dir=str(tmp_path), num_envs=2, num_steps=64, minibatch_size=64, update_epochs=4,
        total_timesteps=128 * 6, checkpoint_freq=3, sim_backend="cpu", learning_rate=1e-3,
    )  # fmt: skip
    return ppo.Args(**{**defaults, **kw})


def _params(run_dir):
    state = torch.load(Path(run_dir) / "checkpoints" / "latest.pt", weights_only=False)
    return state["agent"], state["global_step"]


def test_resume_gives_the_same_parameters(tmp_path):
    straight = ppo.train(_toy_args(tmp_path, exp_name="straight"))
    ppo.train(_toy_args(tmp_path, exp_name="halves", total_timesteps=128 * 3))
    halves = ppo.train(ppo.Args(resume=str(tmp_path / "halves"), total_timesteps=128 * 6))
    a, steps_a = _params(straight)
    b, steps_b = _params(halves)
    assert steps_a == steps_b == 128 * 6
    assert all(torch.equal(a[k], b[k]) for k in a), [k for k in a if not torch.equal(a[k], b[k])]
    rows = list(csv.DictReader(open(halves / "progress.csv")))
    assert [int(r["update"]) for r in rows] == list(range(1, 7))


def _returns(run_dir):
    rows = [r for r in csv.DictReader(open(Path(run_dir) / "progress.csv")) if r["return"]]
    return np.array([float(r["return"]) for r in rows])


@pytest.mark.parametrize("seed", [1, 2])
def test_learns_a_cheap_task(tmp_path, seed):
    run = ppo.train(_toy_args(tmp_path, seed=seed, total_timesteps=16_384, num_steps=128, minibatch_size=128))
    returns = _returns(run)
    first, last = returns[:5].mean(), returns[-5:].mean()
    print(f"seed {seed}: mean return {first:.1f} -> {last:.1f}")
    assert last > first + 10.0  # random: about -35; a policy that reaches the goal: better than -10
    result = ppo.evaluate(ppo.Args(env_id=TOY, seed=seed), _load_agent(run), episodes=10)
    assert result["success_rate"] >= 0.5


def _load_agent(run_dir):
    state = torch.load(Path(run_dir) / "checkpoints" / "latest.pt", weights_only=False)
    agent = ppo.Agent(state["obs_dim"], state["act_dim"], ppo.Args(**ppo._saved_args(state["config"])))
    agent.load_state_dict(state["agent"])
    return agent


@pytest.mark.parametrize("space", ["sym", "asym", "rel", "asymdex"])
def test_short_run_on_block_in_cup(tmp_path, space):
    run = ppo.train(
        ppo.Args(env_id="BlockInCup-v1", space=space, runs_dir=str(tmp_path), num_envs=2, num_steps=16,
                 total_timesteps=64, checkpoint_freq=1, sim_backend="cpu")
    )  # fmt: skip
    assert (run / "config.json").exists() and (run / "progress.csv").exists()
    assert any(name.startswith("events.out.tfevents") for name in os.listdir(run))
    result = ppo.main(
        ppo.Args(evaluate=True, checkpoint=str(run / "checkpoints" / "latest.pt"), num_eval_episodes=1,
                 capture_video=space == "asymdex")
    )  # fmt: skip
    assert 0.0 <= result["success_rate"] <= 1.0
    if space == "asymdex":
        assert (run / "videos" / "eval.mp4").stat().st_size > 1000


@pytest.mark.parametrize("env_id", [t for t in ALL_TASKS if t != "BlockInCup-v1"])
def test_short_run_on_each_other_task(tmp_path, env_id):
    run = ppo.train(
        ppo.Args(env_id=env_id, runs_dir=str(tmp_path), num_envs=2, num_steps=16, total_timesteps=64, sim_backend="cpu")
    )
    result = ppo.main(ppo.Args(evaluate=True, checkpoint=str(run / "checkpoints" / "latest.pt"), num_eval_episodes=1))
    assert 0.0 <= result["success_rate"] <= 1.0 and result["episodes"] == 1


def test_ctrl_c_leaves_a_usable_checkpoint(tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).parent), *sys.path]))
    cmd = [sys.executable, "-m", "asymdex_ms.ppo", "--env-id", TOY, "--runs-dir", str(tmp_path), "--exp-name", "ctrlc",
           "--num-envs", "2", "--num-steps", "64", "--total-timesteps", "100000000", "--sim-backend", "cpu"]  # fmt: skip
    log = tmp_path / "log.txt"
    with open(log, "w") as out_file:
        proc = subprocess.Popen(cmd, env=env, stdout=out_file, stderr=subprocess.STDOUT)
        progress = tmp_path / "ctrlc" / "progress.csv"
        deadline = time.time() + 300
        while time.time() < deadline and (not progress.exists() or len(progress.read_text().splitlines()) < 3):
            time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=120)
    out = log.read_text()
    assert proc.returncode == 0, out[-3000:]
    assert "interrupted" in out
    agent, steps = _params(tmp_path / "ctrlc")
    assert steps >= 2 * 128
    resumed = ppo.train(ppo.Args(resume=str(tmp_path / "ctrlc"), total_timesteps=steps + 128))
    assert _params(resumed)[1] == steps + 128
