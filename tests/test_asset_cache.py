"""The asset cache: processes (or threads) that need the same asset at once build it once, and none fails."""

import threading
import time

from asymdex_ms import assets


def test_builds_started_at_once_build_once_and_all_succeed(tmp_path, monkeypatch):
    monkeypatch.setenv("ASYMDEX_MS_CACHE", str(tmp_path))
    calls, errors, start = [], [], threading.Barrier(3)

    def build(folder):
        calls.append(folder)
        time.sleep(0.5)  # long enough for the others to arrive while it builds
        (folder / "robot.urdf").write_text("<robot/>")

    def need_it():
        start.wait()
        try:
            out = assets.build_once("robot", {"version": 1}, build, outputs=["robot.urdf"])
            assert (out / "robot.urdf").read_text() == "<robot/>"
        except Exception as error:  # noqa: BLE001  (any failure of a builder is the finding)
            errors.append(error)

    threads = [threading.Thread(target=need_it) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == [] and len(calls) == 1
