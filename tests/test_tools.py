"""Video export, the benchmark, and ManiSkill's own tools run on our env ids."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import torch

from asymdex_ms import bench, render


def test_render_writes_a_real_video(tmp_path):
    out = tmp_path / "clip.mp4"
    summary = render.record(render.Args(out=out, steps=12))
    frames = iio.imread(out)
    assert frames.shape == (13, 512, 512, 3)
    assert frames.std() > 10  # not blank
    assert np.abs(frames[-1].astype(float) - frames[0]).mean() > 0.1  # the scene moved
    assert summary["frames"] == 13


def test_bench_reports_each_space():
    rows = bench.main(bench.Args(steps=5, spaces=["asymdex", "sym"]))
    assert [r["space"] for r in rows] == ["asymdex", "sym"]
    assert all(r["steps_per_s"] > 0 and 0 < r["physx_share"] < 1 and 0 < r["base_tracking_share"] < 1 for r in rows)
    assert all(r["torch_ops_per_step"] > 50 for r in rows)  # Eq. 1 alone is more


def test_the_op_count_counts_operators_not_views():
    x = torch.ones(3)
    with bench.CountOps() as counter:
        y = (x * 2 + 1).view(3, 1).sum()  # mul, add, sum; the view is free
    assert counter.count == 3 and y.item() == 9


@pytest.mark.slow
def test_bench_beside_busy_processes_reports_the_ratio_and_the_machines_reference(capsys):
    (row,) = bench.main(bench.Args(steps=5, spaces=["asymdex"], busy=1))
    assert row["busy"] == 1 and row["busy_steps_per_s"] > 0
    assert row["busy_ratio"] > 0 and 0 < row["busy_loop_ratio"] < 1.5
    assert "reference: a plain Python loop keeps" in capsys.readouterr().out


def test_step_breakdown_replays_the_same_motion_with_our_work_made_free():
    # 60 random-action steps of BlockInCup-v1 from seed 0 end an episode (at step 41): the replay resets there too
    path = Path(__file__).parents[1] / "baselines" / "step_breakdown.py"
    spec = importlib.util.spec_from_file_location("step_breakdown", path)
    step_breakdown = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(step_breakdown)
    (row,) = step_breakdown.main(step_breakdown.Args(env_ids=["BlockInCup-v1"], steps=60))
    assert row["resets"] and row["same_motion"], row  # the same sim states at the reset and at the end
    assert all(row[f"{name}_ms"] > 0 for name in step_breakdown.PARTS) and row["rest_ms"] > 0
    assert 0 < row["maniskill_own_ms"] < row["step_ms"] - row["physics_ms"]  # our work was made free
    assert row["physx_share"] < row["ceiling"] < 1


def _run(*args, timeout=600):
    result = subprocess.run(
        [sys.executable, "-m", "asymdex_ms.run", *args], capture_output=True, text=True, timeout=timeout
    )
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-4000:]
    return result.stdout


@pytest.mark.slow
def test_maniskill_random_action_demo():
    out = _run("mani_skill.examples.demo_random_action", "-e", "BlockInCup-v1", "-s", "0")
    # it prints the env it made (our flat action, our control mode as one string) and every step's info
    assert "Action space Box(-1.0, 1.0, (1, 26), float32)" in out and "Control mode pd_joint_pos\n" in out, out[:2000]
    assert "'elapsed_steps': tensor([2]" in out and (
        "terminated tensor([True])" in out or "truncated tensor([True])" in out
    )


@pytest.mark.slow
def test_maniskill_benchmark_cpu_sim():
    out = _run(
        "mani_skill.examples.benchmarking.gpu_sim", "-e", "BlockInCup-v1", "--cpu-sim", "-n", "1", "-c", "pd_joint_pos"
    )
    assert "env.step" in out and "steps/s" in out.lower().replace(" ", "")
