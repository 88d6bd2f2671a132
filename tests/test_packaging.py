"""A non-editable install has every file the package reads: the built wheel holds every data file of the source."""

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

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
