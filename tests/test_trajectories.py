"""Every task's seeded trajectories (``scripts/trajectories.py``: each space, both tabletop phases) are the ones
recorded in ``tests/data/trajectories.json``, to the last bit, on a machine like the one that recorded them: a
refactor changes no behaviour. A change meant to change behaviour records the file anew:
``python scripts/trajectories.py --out tests/data/trajectories.json``."""

import importlib.util
import json
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parent.parent
REFERENCE = ROOT / "tests" / "data" / "trajectories.json"


def _script():
    spec = importlib.util.spec_from_file_location("trajectories", ROOT / "scripts" / "trajectories.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_every_task_s_trajectories_are_the_recorded_ones():
    trajectories, reference = _script(), json.loads(REFERENCE.read_text())
    threads = torch.get_num_threads()  # an earlier test in this process (a PPO run) may have set another count
    torch.set_num_threads(reference["machine"]["torch_threads"])
    try:
        if reference["machine"] != trajectories.machine():
            pytest.skip(f"recorded on {reference['machine']}, here {trajectories.machine()}: may round otherwise")
        now = trajectories.digests(trajectories.record(reference["steps"]))
    finally:
        torch.set_num_threads(threads)
    assert sorted(now) == sorted(reference["trajectories"])
    differ = sorted(k for k in now if now[k] != reference["trajectories"][k])
    assert not differ, differ


def test_a_recording_detects_a_changed_step():
    """The digest sees a change in the last bit of one value."""
    trajectories = _script()
    rows = [[0.1, 0.2], [0.3, 0.4]]
    changed = [[0.1, 0.2], [0.3, 0.4 + 2**-52]]
    assert trajectories.digests({"a": rows}) != trajectories.digests({"a": changed})
    assert trajectories.digests({"a": rows}) == trajectories.digests({"a": [list(r) for r in rows]})
