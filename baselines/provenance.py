"""Where a measurement comes from: the command, the commit, the date and the machine, stored beside its figures."""

import datetime
import os
import subprocess


def provenance(command: str) -> dict:
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    with open("/proc/cpuinfo") as f:
        names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
    return dict(
        command=command,
        commit=commit,
        date=datetime.date.today().isoformat(),
        machine=f"{names[0] if names else '?'}, {os.cpu_count()} cores",
    )
