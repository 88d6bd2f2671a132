"""A non-editable install has every file the package reads: the built wheel holds every data file of the source."""

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def test_the_wheel_ships_every_data_file(tmp_path):
    listed = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        check=True,
        capture_output=True,
        text=True,
    ).stdout.split()
    source = tmp_path / "source"  # a clean copy: a build/ left in the checkout must not fill gaps in the wheel
    for name in listed:
        if (ROOT / name).is_file():
            (source / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, source / name)
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            str(source),
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp_path / "dist"),
        ],
        check=True,
        capture_output=True,
    )
    (wheel,) = (tmp_path / "dist").glob("asymdex_ms-*.whl")
    shipped = set(zipfile.ZipFile(wheel).namelist())
    package = [f for f in listed if f.startswith("asymdex_ms/") and (ROOT / f).is_file()]
    assert any(f.startswith("asymdex_ms/grasp/annotations/") for f in package)  # the files a table start reads
    assert [f for f in package if f not in shipped] == []  # every module and data file


@pytest.mark.slow
def test_the_installed_wheel_runs_the_commands_from_outside_the_repo(tmp_path):
    """The wheel installed on its own (no checkout on the path, the working directory elsewhere) finds its packaged
    configs: ``experiments table2`` lists its tasks and a tiny grid from a packaged config runs."""
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "--no-build-isolation", "-q", "-w", "dist"],
        cwd=tmp_path,
        check=True,
        capture_output=True,
    )
    (wheel,) = (tmp_path / "dist").glob("asymdex_ms-*.whl")
    site = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(wheel)],
        check=True,
        capture_output=True,
    )
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site)}

    def run(*argv):
        return subprocess.run([sys.executable, *argv], cwd=work, env=env, capture_output=True, text=True, timeout=600)

    where = run("-c", "import asymdex_ms; print(asymdex_ms.__file__)")
    assert where.stdout.strip().startswith(str(site)), where.stderr  # the wheel's copy, not the checkout
    assert run("-m", "asymdex_ms.experiments", "table2", "--help").returncode == 0
    grid = run(
        "-m", "asymdex_ms.experiments", "table2", "--tasks", "BlockInCup-v1", "--methods", "monolithic",
        "--seeds", "1", "--total-timesteps", "320", "--eval-episodes", "1", "--out", "grid", "--max-parallel", "1",
    )  # fmt: skip
    assert grid.returncode == 0, grid.stderr[-2000:]
    assert (work / "grid" / "table2.md").read_text().splitlines()[0] == "| task | Monolithic |"
