"""The prepared GPU-sim check runs its plumbing here (``--dry-run``), records a failing stage and goes on, keeps to
its time budget, fails on PhysX's overflow lines in its log and on friction that has no effect, and refuses to run
the real check without CUDA."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from asymdex_ms import gpu_check

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_the_dry_run_runs_every_stage_on_one_task_and_a_ppo_run(tmp_path):
    env = dict(os.environ, PY=sys.executable, OUT=str(tmp_path))
    done = subprocess.run(
        ["bash", "scripts/gpu_check.sh", "--dry-run"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "would run: python -m asymdex_ms.gpu_check" in done.stdout
    result = json.loads((tmp_path / "gpu_check_dry.json").read_text())
    assert result["problems"] == [] and result["physx_overflow_lines"] == []
    task = result["tasks"]["BlockInCup-v1"]
    assert set(task["stage_seconds"]) == {"stress", "speed", "friction", "drift", "speed_1", "speed_compiled"}
    stress = task["stress"]
    assert stress["nonfinite"] == 0 and stress["fell_after_reset"] == 0 and len(stress["resets"]) == 3
    assert stress["state_round_trip_max_obs_error"] < 1e-5 and stress["partial_state_round_trip_max_obs_error"] < 1e-5
    assert task["gpu_memory_config"]["max_rigid_contact_count"] > 0
    speed = task["speed"]
    assert speed["env_steps_per_s"] > 0 and speed["env_steps_per_s_without_nan_check"] > 0
    assert -1 < speed["nan_check_cost_share"] < 1 and 0 < speed["physx_share"] < 1
    assert task["speed_1"]["envs"] == 1 and task["speed_1"]["env_steps_per_s"] > 0
    compiled = task["speed_compiled"]
    assert compiled["env_steps_per_s"] > 0 and compiled["kernels_on_eager"] == []
    low, high = task["friction"]["groups"]["low"], task["friction"]["groups"]["high"]
    assert task["friction"]["friction_takes_effect"] and (low["friction"], high["friction"]) == (0.05, 2.0)
    assert low["median_object_move_m"] > 10 * high["median_object_move_m"]
    assert len(task["drift"]["max_obs_difference_per_step"]) == 20
    ppo = result["ppo"]
    assert ppo["exit_status"] == 0 and ppo["env_steps"] == 24 and ppo["updates"] == 3
    assert ppo["env_only_steps_per_s"] == speed["env_steps_per_s"] and ppo["ppo_to_env_ratio"] > 0
    assert "[ppo] BlockInCup-v1" in (tmp_path / "gpu_check_ppo.log").read_text()
    log = (tmp_path / "gpu_check_dry.log").read_text()
    for stage in ("stress", "speed", "friction", "drift", "speed_1", "speed_compiled", "ppo"):
        assert f"[gpu_check] BlockInCup-v1 {stage}: " in log


def _scan(tmp_path, lines):
    (tmp_path / "x.log").write_text("\n".join(lines) + "\n")
    (tmp_path / "x.json").write_text(json.dumps(dict(problems=[])))
    env = dict(os.environ, PY=sys.executable)
    args = ["bash", "scripts/gpu_check.sh", "--scan-log", str(tmp_path / "x.log"), str(tmp_path / "x.json")]
    done = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    return done, json.loads((tmp_path / "x.json").read_text())


def test_the_log_scan_fails_on_physx_overflow_lines_and_passes_without(tmp_path):
    overflow = "[2025-01-01 00:00:00.000] [SAPIEN] [warning] PxgNarrowphase: Contact buffer OVERFLOW detected"
    done, result = _scan(tmp_path, ["[gpu_check] BlockInCup-v1 stress: fine", overflow, "more"])
    assert done.returncode == 1 and overflow in done.stdout and "1 lines" in done.stdout
    assert result == dict(problems=[], physx_overflow_lines=[overflow])
    done, result = _scan(tmp_path, ["[gpu_check] BlockInCup-v1 stress: fine"])
    assert done.returncode == 0 and result["physx_overflow_lines"] == []


@pytest.mark.slow
def test_a_failing_stage_is_recorded_and_the_check_goes_on(tmp_path, monkeypatch, capsys):
    def broken(env, sizes):
        raise RuntimeError("the friction stage broke")

    monkeypatch.setattr(gpu_check, "friction", broken)
    out = tmp_path / "x.json"
    with pytest.raises(SystemExit) as stop:
        gpu_check.cli_main(["--dry-run", "--tasks", "BlockInCup-v1", "--no-ppo", "--out", str(out)])
    assert stop.value.code == 1
    result = json.loads(out.read_text())
    task = result["tasks"]["BlockInCup-v1"]
    assert task["friction"]["error"] == "RuntimeError" and task["friction"]["message"] == "the friction stage broke"
    assert "in broken" in task["friction"]["traceback"]
    assert task["drift"]["steps"] == 20 and task["speed_1"]["env_steps_per_s"] > 0  # the stages after it ran
    assert result["problems"] == ["BlockInCup-v1 friction: RuntimeError: the friction stage broke"]
    assert "ppo" not in result and "PROBLEM: BlockInCup-v1 friction: RuntimeError" in capsys.readouterr().out


def test_stages_past_the_budget_are_skipped_and_reported(tmp_path):
    out = tmp_path / "x.json"
    result = gpu_check.main(gpu_check.Args(dry_run=True, tasks=["BlockInCup-v1"], out=out, budget_s=0.0))
    saved = json.loads(out.read_text())
    assert saved["tasks"] == result["tasks"] and saved["problems"] == result["problems"]
    task = result["tasks"]["BlockInCup-v1"]
    for stage in ("stress", "drift", "speed_1", "speed_compiled"):
        assert task[stage]["skipped"].startswith("time budget")
    assert "speed" not in task and "friction" not in task  # no env was made for them
    assert result["ppo"]["skipped"].startswith("time budget") and len(result["problems"]) == 5


def test_friction_that_does_not_reach_the_sim_fails_the_friction_stage():
    sizes = gpu_check._sizes(gpu_check.Args(dry_run=True))
    env = gpu_check._make("BlockInCup-v1", 1, "physx_cpu", randomize_friction=True)
    try:
        u = env.unwrapped
        u._friction.apply = lambda env_idx, mu: None  # the coefficients never reach the materials
        result = gpu_check.friction(env, sizes)
    finally:
        env.close()
    assert not result["friction_takes_effect"]
    assert result["groups"]["low"]["median_object_move_m"] == result["groups"]["high"]["median_object_move_m"]


def test_a_trainer_that_dies_at_once_is_reported_at_once(tmp_path, monkeypatch):
    sizes = gpu_check._sizes(gpu_check.Args(dry_run=True))
    monkeypatch.setattr(gpu_check.sys, "executable", "/bin/false")
    started = time.perf_counter()
    result = gpu_check.ppo_run(sizes, tmp_path / "ppo.log", seconds_left=600.0)
    assert time.perf_counter() - started < 10
    assert result["died_early"] and result["exit_status"] == 1 and result["updates"] == 0


@pytest.mark.skipif(torch.cuda.is_available(), reason="a CUDA machine runs the real check")
def test_the_real_check_needs_cuda(capsys, tmp_path):
    with pytest.raises(SystemExit) as stop:
        gpu_check.cli_main(["--out", str(tmp_path / "x.json")])
    assert stop.value.code == 2 and "no CUDA device here" in capsys.readouterr().err
