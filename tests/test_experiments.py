"""The experiment grid on a local Ray: a tiny Table 1 (one task, two spaces, one seed, 512 env steps) writes its
table and curves; a killed trial continues from its checkpoint, and a rerun skips the finished trials."""

import csv
import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from asymdex_ms import cli, experiments, ppo

TASK = "BottleCap-v1"


def _rows(run_dir):
    return list(csv.DictReader(open(run_dir / "progress.csv")))


@pytest.mark.slow
def test_a_tiny_grid_writes_its_table_and_curves_resumes_a_killed_trial_and_skips_finished_ones(tmp_path):
    out = tmp_path / "grid"
    killed = out / "trials" / f"{TASK}__sym__1"
    # a trial stopped half way (as if its node was lost): a checkpoint after 256 of its 512 env steps
    ppo.train(ppo.Args(env_id=TASK, space="sym", seed=1, runs_dir=str(killed.parent), exp_name=killed.name,
                       total_timesteps=256, num_envs=1, sim_backend="cpu"))  # fmt: skip
    first_half = _rows(killed)
    args = experiments.Args(grid="table1", tasks=[TASK], spaces=["sym", "asymdex"], seeds=1, total_timesteps=512,
                            eval_episodes=2, out=str(out), max_parallel=2)  # fmt: skip
    results = experiments.main(args)
    assert sorted(results) == [f"{TASK}__asymdex__1", f"{TASK}__sym__1"]
    rows, config = _rows(killed), json.loads((killed / "config.json").read_text())
    updates = 512 // (config["num_envs"] * config["num_steps"])
    assert [int(r["update"]) for r in rows] == list(range(1, updates + 1))  # continued: every update once
    assert rows[: len(first_half)] == first_half  # the first half is the killed run's, not a restart
    table = (out / "table1.md").read_text().splitlines()
    assert table[0] == "| task | Sym | AsymDex |" and table[2].startswith(f"| {TASK} | ")
    assert (out / "table1.csv").read_text().splitlines()[0] == "task,space,mean,std,seeds,success_rates"
    assert (out / f"{TASK}.png").stat().st_size > 10_000
    done = {name: (out / "trials" / name / "result.json").stat().st_mtime_ns for name in results}
    again = experiments.main(args)  # finished trials are skipped: their results are read back, not remade
    assert again == results
    assert {name: (out / "trials" / name / "result.json").stat().st_mtime_ns for name in results} == done
    assert json.loads((out / "table1_command.json").read_text())["total_timesteps"] == 512


def _lock_holder(lock: Path):
    """The pid of the process with ``lock`` open (the trainer holding its run dir), or None."""
    for fd_dir in Path("/proc").glob("[0-9]*/fd"):
        try:
            if any(os.readlink(fd) == str(lock) for fd in fd_dir.iterdir()):
                return int(fd_dir.parent.name)
        except OSError:  # a process that ended or is not ours to read
            continue
    return None


@pytest.mark.slow
def test_a_trial_whose_process_dies_is_rerun_by_ray(tmp_path):
    """As when a node is lost or a trial is killed for memory: Ray reruns the trial (--max-retries) in the same grid
    command. By hand, a worker node of a 3-node cluster removed mid-trial gave the same (docs/experiments.md)."""
    out = tmp_path / "grid"
    run_dir = out / "trials" / f"{TASK}__sym__1"
    killed = []

    def kill_the_trainer_after_its_first_update():
        deadline = time.monotonic() + 300
        while not killed and time.monotonic() < deadline:
            pid = _lock_holder(run_dir / ".lock") if (run_dir / "progress.csv").exists() and _rows(run_dir) else None
            if pid is not None:
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
            time.sleep(0.2)

    threading.Thread(target=kill_the_trainer_after_its_first_update, daemon=True).start()
    args = experiments.Args(grid="table1", tasks=[TASK], spaces=["sym"], seeds=1, total_timesteps=640,
                            eval_episodes=1, out=str(out), max_parallel=1)  # fmt: skip
    results = experiments.main(args)
    assert killed and list(results) == [run_dir.name]
    assert [int(r["update"]) for r in _rows(run_dir)] == [1, 2, 3, 4, 5]  # the rerun's updates, each once


@pytest.mark.parametrize(
    "argv, message",
    [
        (["table1", "--tasks", "Pour-v1"], "--tasks ['Pour-v1'] not in the table1 grid; valid: "),
        (["arm", "--spaces", "sym", "both"], "--spaces ['both']: valid are ['sym', 'asym', 'rel', 'asymdex']"),
        (["table1", "--seeds", "0"], "--seeds must be at least 1, got 0"),
        (["table1", "--max-retries", "-1"], "--max-retries must be 0 or more, got -1"),
        (["table1", "--config", "nowhere.json"], "--config nowhere.json: no such file"),
    ],
)
def test_grid_user_errors_are_one_line(capsys, argv, message):
    with pytest.raises(SystemExit) as stopped:
        experiments.cli_main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert (
        stopped.value.code == 2
        and len(err) == 1
        and err[0].startswith(f"python -m asymdex_ms.experiments: error: {message}")
    )


def test_a_config_file_sets_the_grid_and_flags_given_override_it():
    argv = ["table1", "--config", "table1_cpu", "--seeds", "1"]
    args = experiments.with_config(experiments.Args(grid="table1", config=argv[2], seeds=1), argv)
    assert (args.seeds, args.spaces, args.total_timesteps, args.num_steps) == (1, ["sym", "asymdex"], 32768, 128)
    assert len(experiments.check(args)) == 4 * 2 * 1  # Table 1's four tasks


@pytest.mark.slow
def test_a_tiny_table2_trains_each_method_s_stages_and_evaluates_the_pipeline(tmp_path):
    out = tmp_path / "table2"
    args = experiments.Args(grid="table2", tasks=[TASK], methods=["monolithic", "asymdex"], seeds=1,
                            total_timesteps=640, eval_episodes=1, out=str(out), max_parallel=2)  # fmt: skip
    results = experiments.main(args)
    assert sorted(results) == [f"{TASK}__asymdex__1", f"{TASK}__monolithic__1"]
    stages = json.loads((out / "trials" / f"{TASK}__asymdex__1" / "stages.json").read_text())["stages"]
    assert [s["kind"] for s in stages] == ["grasp", "interaction"] and sum(s["trained_steps"] for s in stages) == 640
    assert results[f"{TASK}__asymdex__1"]["evaluation"]["episodes"] == 1  # the pipeline, from the table
    steps = [int(r["global_step"]) for r in results[f"{TASK}__asymdex__1"]["curves"]]
    assert steps == sorted(steps) and steps[-1] == 640  # the stages' curves one after the other
    assert (out / "table2.md").read_text().splitlines()[0] == "| task | Monolithic | AsymDex |"


def test_the_table_bolds_each_row_s_best_ties_alike_and_no_row_of_zeros(tmp_path):
    rates = {"BottleCap-v1": (0.1, 0.3), "Switch-v1": (0.2, 0.2), "Stack-v1": (0.0, 0.0)}
    results = {
        experiments.Trial(task, space, 1).name: {"evaluation": {"success_rate": rate}}
        for task, pair in rates.items()
        for space, rate in zip(("sym", "asymdex"), pair, strict=True)
    }
    table = experiments.write_table("table1", list(rates), ["sym", "asymdex"], 1, results, tmp_path)
    assert table.read_text().splitlines()[2:] == [
        "| BottleCap-v1 | 10.0 ± 0.0 | **30.0 ± 0.0** |",
        "| Switch-v1 | **20.0 ± 0.0** | **20.0 ± 0.0** |",
        "| Stack-v1 | 0.0 ± 0.0 | 0.0 ± 0.0 |",
    ]


def test_progress_shows_each_running_trial_and_a_two_stage_trial_s_stage(capsys):
    trials = [experiments.Trial(TASK, m, 1) for m in ("monolithic", "asymdex")] + [experiments.Trial(TASK, "sym", 2)]
    reports = {trials[1].name: dict(global_step=96, success_once=0.25, stage="grasp_facilitating")}
    experiments._show(trials, {trials[0].name: {}}, {}, reports)
    lines = capsys.readouterr().out.splitlines()
    assert lines == [
        "[grid] done 1 | failed 0 | running 1 | pending 1",
        f"  {trials[1].name}: stage grasp_facilitating, 96 steps, success 0.25",
    ]


def test_track_without_wandb_is_a_user_error_before_anything_is_written(tmp_path, monkeypatch):
    find_spec = experiments.importlib.util.find_spec
    monkeypatch.setattr(experiments.importlib.util, "find_spec", lambda n: None if n == "wandb" else find_spec(n))
    args = experiments.Args(grid="table1", tasks=[TASK], out=str(tmp_path / "grid"), track=True)
    with pytest.raises(cli.UserError, match="pip install wandb"):
        experiments.main(args)
    assert not (tmp_path / "grid").exists()
