"""Every command line: a user error is one line and a non-zero exit, --help describes every flag."""

import dataclasses
import re

import pytest

from asymdex_ms import bench, ppo, render, solve
from asymdex_ms.grasp import search, show, two_stage

TOOLS = {"ppo": ppo, "render": render, "bench": bench, "solve": solve, "grasp.search": search, "grasp.show": show}


def _error_line(capsys, tool, argv):
    """Run a tool's command line in this process; return its stderr after checking it is one line, exit 2."""
    with pytest.raises(SystemExit) as stop:
        tool.cli_main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert stop.value.code == 2, err
    assert len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--total-timesteps", "0"], "--total-timesteps must be at least 1"),
        (["--num-envs", "0"], "--num-envs must be at least 1"),
        (["--num-envs", "-1"], "--num-envs must be at least 1"),
        (["--env-id", "Nope-v1"], "unknown env id 'Nope-v1'; the AsymDex envs are \\['BlockInCup-v1'"),
        (["--alpha", "1.5"], "--alpha must be in \\[0, 1\\]"),
        (["--evaluate"], "--evaluate needs --checkpoint"),
        (["--evaluate", "--checkpoint", "missing.pt"], "no checkpoint at missing.pt"),
        (["--resume", "no_such_run"], "no run there"),
        (
            [
                "--env-id",
                "Switch-v1",
                "--num-envs",
                "1",
                "--num-steps",
                "4",
                "--total-timesteps",
                "4",
                "--sim-backend",
                "cpu",
                "--env-kwargs",
                "start",
                "table",
            ],
            "Switch-v1 has only the in-hand start|SwitchEnv has only the in-hand start",
        ),
    ],
)
def test_ppo_user_errors_are_one_line(capsys, tmp_path, monkeypatch, argv, message):
    monkeypatch.chdir(tmp_path)
    line = _error_line(capsys, ppo, argv)
    assert line.startswith("python -m asymdex_ms.ppo: error: ") and re.search(message, line), line
    assert not (tmp_path / "runs").exists()  # nothing was written


def test_a_damaged_checkpoint_is_named(capsys, tmp_path):
    damaged = tmp_path / "latest.pt"
    damaged.write_bytes(b"\x80\x04 not a checkpoint")
    line = _error_line(capsys, ppo, ["--evaluate", "--checkpoint", str(damaged)])
    assert f"checkpoint {damaged} is damaged" in line


def test_other_tools_refuse_bad_input_in_one_line(capsys, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert "cannot write" in _error_line(capsys, render, ["--out", str(blocker / "clip.mp4")])  # before rendering
    assert "unknown env id 'Nope-v1'" in _error_line(capsys, render, ["--env-id", "Nope-v1"])
    assert "--spaces must be some of" in _error_line(capsys, bench, ["--spaces", "both"])
    assert "no such file" in _error_line(capsys, two_stage, ["train", "--config", str(tmp_path / "none.json")])
    assert "no two-stage run there" in _error_line(capsys, two_stage, ["evaluate", "--run", str(tmp_path)])
    assert "no tabletop start" in _error_line(capsys, show, ["--env-id", "Stack-v1"])
    assert "--candidates and --seeds must be at least 1" in _error_line(capsys, search, ["--seeds", "0"])


@pytest.mark.slow
def test_render_names_the_video_after_the_env(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    summary = render.record(render.Args(env_id="Switch-v1", steps=1))
    assert summary["path"] == "videos/Switch-v1.mp4" and (tmp_path / "videos" / "Switch-v1.mp4").stat().st_size > 0


def _undocumented(help_text: str, cls) -> list:
    """The flags of ``cls`` whose --help entry says no more than its type and default."""
    text = re.sub(r"[│╭╮╰╯─]", " ", help_text.split("show this help message and exit", 1)[1])  # the flags
    missing = []
    for f in dataclasses.fields(cls):
        flag = "--" + f.name.replace("_", "-")
        found = re.search(re.escape(flag) + r"(?:,\s*--no-[\w-]+)?\s(.*?)(?=\n\s*--[a-z]|\Z)", text, re.S)
        words = re.sub(r"\(default: .*?\)|\{[^}]*\}\|?|\b[A-Z]+\b", " ", found.group(1)).split() if found else []
        if len(words) < 2:
            missing.append(flag)
    return missing


@pytest.mark.parametrize("name", list(TOOLS) + ["grasp.two_stage train", "grasp.two_stage evaluate"])
def test_help_names_the_command_and_describes_every_flag(capsys, monkeypatch, name):
    monkeypatch.setenv("COLUMNS", "220")
    module, _, sub = name.partition(" ")
    tool = two_stage if module == "grasp.two_stage" else TOOLS[module]
    with pytest.raises(SystemExit) as stop:
        tool.cli_main(([sub] if sub else []) + ["--help"])
    out = capsys.readouterr().out
    assert stop.value.code == 0
    assert f"usage: python -m asymdex_ms.{module}" in out
    cls = {"train": two_stage.Train, "evaluate": two_stage.Evaluate}.get(sub) or tool.Args
    assert _undocumented(out, cls) == []
    if module in ("ppo", "render", "bench"):
        assert "BlockInCup-v1, BlockInCupArm-v1, BottleCap-v1, Pour-v1, Stack-v1, Switch-v1, TwistLid-v1" in out
    if module in ("ppo", "render"):
        assert "{sym,asym,rel,asymdex}" in out
    if module == "grasp.search":
        assert "{dominant,facilitating}" in out
    if module == "solve":
        assert "Tasks with a solution: BlockInCup-v1, BlockInCupArm-v1, BottleCap-v1, Pour-v1, Stack-v1" in out
    if sub == "train":
        assert "asymdex, 2-stage-sym or monolithic" in out
