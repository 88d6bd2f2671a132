"""The prepared GPU-sim check runs its plumbing here (``--dry-run``), and refuses to run the real check without CUDA."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from asymdex_ms import gpu_check

ROOT = Path(__file__).resolve().parent.parent


def test_the_dry_run_checks_one_task_and_a_ppo_run(tmp_path):
    env = dict(os.environ, PY=sys.executable, OUT=str(tmp_path))
    done = subprocess.run(
        ["bash", "scripts/gpu_check.sh", "--dry-run"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "would run: python -m asymdex_ms.gpu_check" in done.stdout
    result = json.loads((tmp_path / "gpu_check_dry.json").read_text())
    task = result["tasks"]["BlockInCup-v1"]
    assert task["nonfinite"] == 0 and task["fell_after_reset"] == 0 and len(task["resets"]) == 3
    assert task["state_round_trip_max_obs_error"] < 1e-5 and task["partial_state_round_trip_max_obs_error"] < 1e-5
    assert len(task["drift"]["max_obs_difference_per_step"]) == 20 and task["speed"][0]["env_steps_per_s"] > 0
    assert result["ppo"]["exit_status"] == 0 and result["ppo"]["env_steps"] == 24


@pytest.mark.skipif(torch.cuda.is_available(), reason="a CUDA machine runs the real check")
def test_the_real_check_needs_cuda(capsys, tmp_path):
    with pytest.raises(SystemExit) as stop:
        gpu_check.cli_main(["--out", str(tmp_path / "x.json")])
    assert stop.value.code == 2 and "no CUDA device here" in capsys.readouterr().err
