"""A non-editable install has every file the package reads: the built wheel holds every data file of the source."""
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_the_wheel_ships_every_data_file(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "--no-build-isolation", "-q",
                    "-w", str(tmp_path)], check=True, capture_output=True)  # fmt: skip
    (wheel,) = tmp_path.glob("asymdex_ms-*.whl")
    shipped = set(zipfile.ZipFile(wheel).namelist())
    tracked = subprocess.run(["git", "ls-files", "asymdex_ms"], cwd=ROOT, check=True, capture_output=True, text=True)
    data = [f for f in tracked.stdout.split() if not f.endswith(".py")]
    assert any(f.startswith("asymdex_ms/grasp/annotations/") for f in data)  # the files a table start reads
    assert [f for f in data if f not in shipped] == []
    assert [f for f in tracked.stdout.split() if f not in shipped] == []  # and every module
