"""The PPO trainer: its pieces against references, resume equivalence, learning, and every space."""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import ALL_TASKS

from asymdex_ms import cli, ppo
from asymdex_ms.vec_env import Envs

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


def test_only_failures_are_dead_ends_unless_successes_are_told_to_be():
    terminated = torch.tensor([True, True, False, False])
    success = torch.tensor([True, False, False, True])  # a success, a failure, running, a success at a time limit
    assert ppo.dead_ends(terminated, success, bootstrap_success=True).tolist() == [False, True, False, False]
    assert ppo.dead_ends(terminated, success, bootstrap_success=False).tolist() == [True, True, False, False]


@pytest.mark.parametrize("bootstrap_success", [True, False])
def test_the_trainer_bootstraps_successes_by_default(tmp_path, monkeypatch, bootstrap_success):
    """The toy's episodes end only by success or time limit: by default nothing in a rollout is a dead end, and with
    --no-bootstrap-success its successes are."""
    seen = []

    def gae(rewards, values, terminated, ended, *rest):
        seen.append((terminated.sum().item(), ended.sum().item()))
        return compute_gae(rewards, values, terminated, ended, *rest)

    compute_gae = ppo.compute_gae
    monkeypatch.setattr(ppo, "compute_gae", gae)
    args = _toy_args(tmp_path, total_timesteps=128 * 2, env_kwargs={"success_radius": "1.0"})
    ppo.train(replace(args, bootstrap_success=bootstrap_success))
    dead_ends, ends = map(sum, zip(*seen, strict=True))
    assert ends > 0  # with a 1 m goal radius, random actions succeed often
    assert (dead_ends == 0) if bootstrap_success else (dead_ends > 0), seen  # without: each success is one


@pytest.mark.parametrize("cores, threads", [(8, {1, 2}), (1, {1})])
def test_a_cpu_update_takes_one_thread_per_env_worker_not_every_core(tmp_path, monkeypatch, cores, threads):
    """Other runs may hold the other cores (a grid's trials, a second training), and a thread pool on busy cores
    stalls: the update takes only the cores its workers hand back while they wait, and never more than there are."""
    monkeypatch.setattr(ppo.os, "cpu_count", lambda: cores)
    counts, set_threads = [], torch.set_num_threads
    monkeypatch.setattr(torch, "set_num_threads", lambda n: (counts.append(n), set_threads(n)))
    ppo.train(_toy_args(tmp_path, total_timesteps=128 * 2))
    assert set(counts[:-1]) == threads, counts  # rollout on 1, update on min(cores, 2 workers); last: the caller's


def test_a_run_saved_before_bootstrap_success_existed_keeps_dead_end_successes():
    config = json.loads(json.dumps(asdict(ppo.Args())))
    del config["bootstrap_success"]
    assert ppo.Args(**ppo._saved_args(config)).bootstrap_success is False
    assert ppo.Args(**ppo._saved_args({**config, "bootstrap_success": True})).bootstrap_success is True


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


def test_the_update_starts_from_the_policy_that_acted(tmp_path):
    """With a learning rate too small to move the weights, the probability ratio stays 1: the update's
    log-probabilities are the rollout's (the normalizer must not change between the two)."""
    run = ppo.train(_toy_args(tmp_path, learning_rate=1e-12, desired_kl=0.0, total_timesteps=128 * 3))
    kls = [float(r["kl"]) for r in csv.DictReader((Path(run) / "progress.csv").read_text().splitlines())]
    assert len(kls) == 3 and max(abs(k) for k in kls) < 1e-9, kls  # 2e-6 when the normalizer was updated first


def _toy_args(tmp_path, **kw):
    defaults = dict(
        env_id=TOY,
        runs_dir=str(tmp_path),
        num_envs=2,
        num_steps=64,
        minibatch_size=64,
        update_epochs=4,
        total_timesteps=128 * 6,
        checkpoint_freq=3,
        sim_backend="cpu",
        learning_rate=1e-3,
    )
    return ppo.Args(**{**defaults, **kw})


def _params(run_dir):
    state = torch.load(Path(run_dir) / "checkpoints" / "latest.pt", weights_only=True)
    return state["agent"], state["global_step"]


@pytest.mark.slow
def test_resume_gives_the_same_parameters(tmp_path):
    caller = torch.get_num_threads()
    torch.set_num_threads(1)  # a run must not depend on its caller's thread count (the agent's init rounds by it)
    straight = ppo.train(_toy_args(tmp_path, exp_name="straight"))
    assert torch.get_num_threads() == 1  # and leaves it as it was
    torch.set_num_threads(2)
    ppo.train(_toy_args(tmp_path, exp_name="halves", total_timesteps=128 * 3))
    torch.set_num_threads(caller)
    halves = ppo.train(ppo.Args(resume=str(tmp_path / "halves"), total_timesteps=128 * 6))
    a, steps_a = _params(straight)
    b, steps_b = _params(halves)
    assert steps_a == steps_b == 128 * 6
    assert all(torch.equal(a[k], b[k]) for k in a), [k for k in a if not torch.equal(a[k], b[k])]
    rows = list(csv.DictReader(Path(halves / "progress.csv").read_text().splitlines()))
    assert [int(r["update"]) for r in rows] == list(range(1, 7))


def _returns(run_dir):
    rows = [r for r in csv.DictReader((Path(run_dir) / "progress.csv").read_text().splitlines()) if r["return"]]
    return np.array([float(r["return"]) for r in rows])


@pytest.mark.slow
def test_learns_a_cheap_task(tmp_path, seed=1):
    run = ppo.train(_toy_args(tmp_path, seed=seed, total_timesteps=16_384, num_steps=128, minibatch_size=128))
    returns = _returns(run)
    first, last = returns[:5].mean(), returns[-5:].mean()
    print(f"seed {seed}: mean return {first:.1f} -> {last:.1f}")
    assert last > first + 10.0  # random: about -35; a policy that reaches the goal: better than -10
    result = ppo.evaluate(ppo.Args(env_id=TOY, seed=seed), _load_agent(run), episodes=10)
    assert result["success_rate"] >= 0.5


def _load_agent(run_dir):
    state = torch.load(Path(run_dir) / "checkpoints" / "latest.pt", weights_only=True)
    agent = ppo.Agent(state["obs_dim"], state["act_dim"], ppo.Args(**ppo._saved_args(state["config"])))
    agent.load_state_dict(state["agent"])
    return agent


def _evaluated_twice(run, **kwargs):
    """Evaluate a run's checkpoint twice: deterministic episodes from the same seeds give the same result."""
    args = ppo.Args(evaluate=True, checkpoint=str(run / "checkpoints" / "latest.pt"), num_eval_episodes=1, **kwargs)
    first, second = ppo.main(args), ppo.main(replace(args, capture_video=False))
    assert first == second and first["episodes"] == 1
    assert np.isfinite(first["mean_return"]) and first["mean_return"] != 0.0
    return first


def _evaluated_once(run):
    result = ppo.main(ppo.Args(evaluate=True, checkpoint=str(run / "checkpoints" / "latest.pt"), num_eval_episodes=1))
    assert result["episodes"] == 1 and np.isfinite(result["mean_return"]) and result["mean_return"] != 0.0
    return result


@pytest.mark.parametrize("space", ["sym", "asym", "rel", "asymdex"])
@pytest.mark.slow
def test_short_run_on_block_in_cup(tmp_path, space):
    run = ppo.train(
        ppo.Args(
            env_id="BlockInCup-v1",
            space=space,
            runs_dir=str(tmp_path),
            num_envs=2,
            num_steps=16,
            total_timesteps=64,
            checkpoint_freq=1,
            sim_backend="cpu",
        )
    )
    config = json.loads((run / "config.json").read_text())
    # the values the run used, not the defaults' None
    assert (config["num_envs"], config["alpha"], config["sim_backend"], config["total_timesteps"]) == (
        2,
        0.5,
        "cpu",
        64,
    )
    assert len(list(csv.DictReader(Path(run / "progress.csv").read_text().splitlines()))) == 2
    assert any(name.startswith("events.out.tfevents") for name in os.listdir(run))
    if space == "asymdex":  # the evaluation repeats itself and records its first episode
        _evaluated_twice(run, capture_video=True)
        assert (run / "videos" / "eval.mp4").stat().st_size > 1000
    else:
        _evaluated_once(run)


@pytest.mark.slow
def test_training_records_a_clip_at_each_evaluation(tmp_path):
    run = ppo.train(
        ppo.Args(
            env_id="BlockInCup-v1",
            runs_dir=str(tmp_path),
            num_envs=2,
            num_steps=16,
            total_timesteps=64,
            sim_backend="cpu",
            eval_freq=2,
            num_eval_episodes=1,
            capture_video=True,
        )
    )
    assert sorted(p.name for p in (run / "videos").iterdir()) == ["update_000002.mp4"]
    assert (run / "videos" / "update_000002.mp4").stat().st_size > 1000
    assert (run / "checkpoints" / "best.pt").exists()


@pytest.mark.parametrize("env_id", [t for t in ALL_TASKS if t != "BlockInCup-v1"])
@pytest.mark.slow
def test_short_run_on_each_other_task(tmp_path, env_id):
    run = ppo.train(
        ppo.Args(env_id=env_id, runs_dir=str(tmp_path), num_envs=1, num_steps=32, total_timesteps=64, sim_backend="cpu")
    )
    _evaluated_once(run)


def _start_trainer(tmp_path, name, *flags):
    """A trainer process on the toy env, once it has logged ``rows`` updates: (process, its log file)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).parent), *sys.path]))
    cmd = [
        sys.executable,
        "-m",
        "asymdex_ms.ppo",
        "--env-id",
        TOY,
        "--runs-dir",
        str(tmp_path),
        "--exp-name",
        name,
        "--num-envs",
        "2",
        "--num-steps",
        "64",
        "--total-timesteps",
        "100000000",
        "--sim-backend",
        "cpu",
        *flags,
    ]
    log = tmp_path / f"{name}.log"
    with open(log, "w") as out:  # the child keeps its own copy of the descriptor
        proc = subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT)
    return proc, log


def _wait_for_rows(run_dir, rows, proc):
    progress = run_dir / "progress.csv"
    deadline = time.time() + 300
    while not progress.exists() or len(progress.read_text().splitlines()) < rows + 1:
        assert proc.poll() is None, "the trainer stopped early"
        if time.time() > deadline:
            proc.kill()
            pytest.fail(f"the trainer logged fewer than {rows} updates in 300 s")
        time.sleep(0.2)


@pytest.mark.parametrize("stop, exit_status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
@pytest.mark.slow
def test_a_stopped_run_saves_and_exits_as_a_shell_reports_it(tmp_path, stop, exit_status):
    proc, log = _start_trainer(tmp_path, "stopped")
    _wait_for_rows(tmp_path / "stopped", 2, proc)
    proc.send_signal(stop)
    proc.wait(timeout=120)
    out = log.read_text()
    assert proc.returncode == exit_status, out[-3000:]
    assert "[ppo] toy_env:PointReach-v0 | space asymdex" in out and "128 env steps per update" in out  # the banner
    assert "interrupted: saved the state after update" in out and "Traceback" not in out
    assert "step/s" in out and "update/s" not in out  # the progress bar counts env steps
    agent, steps = _params(tmp_path / "stopped")
    assert steps >= 2 * 128
    resumed = ppo.train(ppo.Args(resume=str(tmp_path / "stopped"), total_timesteps=steps + 128))
    assert _params(resumed)[1] == steps + 128


@pytest.mark.slow
def test_a_killed_run_resumes_without_logging_an_update_twice(tmp_path):
    # checkpoints every 5 updates, the kill after 6 rows: the trainer may run a few updates on before the kill
    # lands (the toy env is fast) and still not reach the next checkpoint at 10
    proc, _ = _start_trainer(tmp_path, "killed", "--checkpoint-freq", "5")
    _wait_for_rows(tmp_path / "killed", 6, proc)
    proc.kill()  # kill -9: no save, the updates after the checkpoint are lost
    proc.wait(timeout=60)
    saved = ppo.load_checkpoint(tmp_path / "killed" / "checkpoints" / "latest.pt")["update"]
    assert saved % 5 == 0
    logged = [
        int(r["update"]) for r in csv.DictReader(Path(tmp_path / "killed" / "progress.csv").read_text().splitlines())
    ]
    assert max(logged) > saved  # the log ran ahead of the checkpoint
    ppo.train(ppo.Args(resume=str(tmp_path / "killed"), total_timesteps=(saved + 2) * 128))
    rows = [
        int(r["update"]) for r in csv.DictReader(Path(tmp_path / "killed" / "progress.csv").read_text().splitlines())
    ]
    assert rows == list(range(1, saved + 3))
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(tmp_path / "killed"))
    events.Reload()
    steps = [e.step for e in events.Scalars("train/kl")]
    assert steps == [128 * u for u in range(1, saved + 3)]  # TensorBoard dropped the lost updates too


def test_same_seed_runs_on_a_real_task_are_the_same(tmp_path):
    """Through auto-resets (episodes of 12 steps in 3 updates of 16): the CPU workers are seeded by the run."""
    args = dict(
        env_id="Switch-v1",
        runs_dir=str(tmp_path),
        num_envs=1,
        num_steps=16,
        total_timesteps=48,
        sim_backend="cpu",
        env_kwargs=dict(max_episode_steps=12),
    )
    first = ppo.train(ppo.Args(exp_name="first", **args))
    second = ppo.train(ppo.Args(exp_name="second", **args))
    a, b = _params(first)[0], _params(second)[0]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_building_cpu_envs_leaves_the_trainer_as_it_was():
    """gymnasium builds the first env in the trainer's process too: it must not take the trainer's signals, RNG or
    threads (only worker processes ignore SIGINT/SIGTERM and reseed)."""
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    rng, threads = torch.get_rng_state(), torch.get_num_threads()
    envs = Envs(TOY, {}, 1, gpu=False, seed=3)
    envs.close()
    assert {s: signal.getsignal(s) for s in handlers} == handlers
    assert torch.equal(torch.get_rng_state(), rng) and torch.get_num_threads() == threads


def test_cpu_workers_see_the_trainer_s_environment_as_it_is_when_they_start(monkeypatch):
    """Workers are forked from a server started with the first envs of a process: each still gets the trainer's
    environment variables of the moment its envs are made, as a spawned worker would."""
    Envs(TOY, {}, 1, gpu=False).close()  # the server runs from here on
    monkeypatch.setenv("ASYMDEX_MS_PROBE", "set later")
    envs = Envs(TOY, {}, 1, gpu=False)
    try:
        assert envs.base_attr("environ").get("ASYMDEX_MS_PROBE") == "set later"
    finally:
        envs.close()


@pytest.mark.slow
def test_a_second_trainer_on_the_same_run_is_refused(tmp_path):
    proc, _ = _start_trainer(tmp_path, "busy")
    try:
        _wait_for_rows(tmp_path / "busy", 1, proc)
        with pytest.raises(cli.UserError, match="in use by another trainer"):
            ppo.train(_toy_args(tmp_path, exp_name="busy"))
        with pytest.raises(cli.UserError, match="in use by another trainer"):
            ppo.train(ppo.Args(resume=str(tmp_path / "busy")))
    finally:
        proc.kill()
        proc.wait(timeout=60)


def test_a_failed_start_leaves_no_run_dir(tmp_path):
    with pytest.raises(ValueError, match="unknown kwargs"):
        ppo.train(
            ppo.Args(
                env_id="Switch-v1",
                runs_dir=str(tmp_path),
                num_envs=1,
                num_steps=8,
                total_timesteps=8,
                sim_backend="cpu",
                env_kwargs=dict(colour="red"),
            )
        )
    assert list(tmp_path.iterdir()) == []


def test_a_diverging_update_keeps_the_last_good_checkpoint(tmp_path):
    args = _toy_args(
        tmp_path, exp_name="nan", checkpoint_freq=2, total_timesteps=128 * 8, env_kwargs=dict(nan_reward_after=200)
    )
    with pytest.raises(cli.TrainingError, match="NaN or infinite"):
        ppo.train(args)
    state = ppo.load_checkpoint(tmp_path / "nan" / "checkpoints" / "latest.pt")
    assert state["update"] == 2  # each env's reward turns NaN in its 201st step, during update 4
    assert all(torch.isfinite(v).all() for v in state["agent"].values() if v.is_floating_point())


@pytest.mark.slow
def test_evaluations_during_training_are_logged_keep_the_best_and_leave_the_run_unchanged(tmp_path):
    plain = ppo.train(_toy_args(tmp_path, exp_name="plain"))
    evaluated = ppo.train(_toy_args(tmp_path, exp_name="evaluated", eval_freq=2, num_eval_episodes=3))
    a, b = _params(plain)[0], _params(evaluated)[0]
    assert all(torch.equal(a[k], b[k]) for k in a)  # the evaluations take nothing from the training's randomness
    rows = list(csv.DictReader(Path(evaluated / "eval.csv").read_text().splitlines()))
    assert [int(r["update"]) for r in rows] == [2, 4, 6] and all(r["episodes"] == "3" for r in rows)
    best = max(rows, key=lambda r: (float(r["success_rate"]), float(r["return"])))
    state = ppo.load_checkpoint(evaluated / "checkpoints" / "best.pt")
    assert state["update"] == int(best["update"])
    assert tuple(state["best_eval"]) == (float(best["success_rate"]), float(best["return"]))
    # a resumed run keeps the evaluations logged up to its checkpoint, and logs none twice
    halves = ppo.train(
        _toy_args(tmp_path, exp_name="halves", eval_freq=2, num_eval_episodes=3, total_timesteps=128 * 3)
    )
    ppo.train(ppo.Args(resume=str(halves), total_timesteps=128 * 6))
    assert [int(r["update"]) for r in csv.DictReader(Path(halves / "eval.csv").read_text().splitlines())] == [2, 4, 6]


def test_periodic_checkpoints_are_kept(tmp_path):
    ppo.train(_toy_args(tmp_path, exp_name="kept", checkpoint_freq=1, keep_checkpoints=2))
    names = sorted(p.name for p in (tmp_path / "kept" / "checkpoints").iterdir())
    assert names == ["latest.pt", "update_000005.pt", "update_000006.pt"]
    assert ppo.load_checkpoint(tmp_path / "kept" / "checkpoints" / "update_000005.pt")["update"] == 5


def test_resume_on_a_real_task_restores_the_envs_exactly(tmp_path):
    """What resume guarantees on a simulated task (docs/training.md, "Resuming a run"), here one with observation
    noise: two fresh runs with the same seed are the same, through auto-resets; a restored env shows the observation the
    original showed, ends its episode at the same step and starts the next episode in the same state, noise included.
    (Within an episode the continuation may drift: PhysX's contact warm start is in no state.)"""
    g = torch.Generator().manual_seed(0)
    actions = [torch.rand(2, 22, generator=g) * 2 - 1 for _ in range(10)]
    kwargs = dict(max_episode_steps=6, obs_mode="state")
    a, b = (Envs("BlockInCupArm-v1", kwargs, 2, gpu=False, seed=4) for _ in range(2))
    try:
        a.reset(seed=4)
        b.reset(seed=4)
        run_a, run_b, state = [], [], None
        for t, action in enumerate(actions):
            run_a.append(a.step(action))
            run_b.append(b.step(action))
            if t == 2:
                state = a.get_state()
        assert run_a[5][4].all()  # both envs' episodes ended at step 6 and were reset
        assert all(torch.equal(x[0], y[0]) for x, y in zip(run_a, run_b, strict=True))  # fresh same-seed envs agree
        # the restored observation, to float32's last bit: set_state recomputes link poses from the joint positions,
        # which can round differently from the simulated ones (6e-8 with the dominant arm rooted 1.59 m away)
        assert torch.allclose(b.set_state(state), run_a[2][0], rtol=0.0, atol=1e-6)
        after = [b.step(action) for action in actions[3:]]
        assert [x[4].tolist() for x in after] == [x[4].tolist() for x in run_a[3:]]  # the same episode end
        assert torch.equal(after[2][0], run_a[5][0])  # the next episode's start
    finally:
        a.close()
        b.close()


class _FakeWandb:
    """Stands in for the wandb module: records what the trainer asks of it."""

    def __init__(self):
        self.inits, self.exit_codes = [], []

    def init(self, **kwargs):
        self.inits.append(kwargs)
        return self

    def finish(self, exit_code=None):
        self.exit_codes.append(exit_code)


def test_track_logs_each_run_to_one_wandb_run_that_a_resume_continues(tmp_path, monkeypatch):
    import importlib.machinery
    import types

    fake = _FakeWandb()
    module = types.ModuleType("wandb")
    module.__spec__ = importlib.machinery.ModuleSpec("wandb", None)
    module.init = fake.init
    monkeypatch.setitem(sys.modules, "wandb", module)
    args = _toy_args(tmp_path, exp_name="tracked", total_timesteps=128, track=True, wandb_group="grid")
    run_dir = ppo.train(args)
    ppo.train(ppo.Args(resume=str(run_dir), total_timesteps=256))
    first, resumed = fake.inits
    assert first["id"] == resumed["id"] == (run_dir / "wandb_id.txt").read_text().strip()
    assert first["resume"] == "allow" and first["sync_tensorboard"] and first["dir"] == str(run_dir)
    assert first["group"] == "grid" and first["name"] == "grid/tracked" and first["project"] == "asymdex_ms"
    assert first["config"]["env_id"] == TOY and fake.exit_codes == [0, 0]
    assert list(run_dir.glob("events.out.tfevents.*"))  # TensorBoard is still written
    stale = tmp_path / "failed"  # a start that failed before its first checkpoint left its W&B id behind
    stale.mkdir()
    (stale / "wandb_id.txt").write_text("stale")
    ppo.train(_toy_args(tmp_path, exp_name="failed", total_timesteps=128, track=True))
    assert fake.inits[-1]["id"] != "stale"  # a fresh run is a fresh W&B run
    nan_after_200 = {"nan_reward_after": 200}
    diverging = _toy_args(tmp_path, exp_name="nan", total_timesteps=1024, track=True, env_kwargs=nan_after_200)
    with pytest.raises(cli.TrainingError):
        ppo.train(diverging)
    assert fake.exit_codes[-1] == 1  # a run that failed is marked failed in W&B


def test_track_without_wandb_is_a_user_error(tmp_path, monkeypatch):
    find_spec = ppo.importlib.util.find_spec
    monkeypatch.setattr(ppo.importlib.util, "find_spec", lambda name: None if name == "wandb" else find_spec(name))
    with pytest.raises(cli.UserError, match="pip install wandb"):
        ppo.train(_toy_args(tmp_path, track=True))
    assert not list(tmp_path.iterdir())  # nothing written
