"""Where a measurement comes from (the command, the commit, the date and the machine, stored beside its figures),
and the per-task loop the baseline scripts share."""

import datetime
import json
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


def solved_env_ids(env_ids: list) -> list:
    """The tasks asked for (default: every task with a reference solution), or a UserError naming the others."""
    from asymdex_ms import cli
    from asymdex_ms.solutions import SOLUTIONS

    env_ids = env_ids or sorted(SOLUTIONS)
    unknown = sorted(set(env_ids) - set(SOLUTIONS))
    if unknown:
        raise cli.UserError(f"--env-ids: no reference solution for {unknown}; valid: {sorted(SOLUTIONS)}")
    return env_ids


def rows_per_task(env_ids: list, measure, json_out, command: str, args) -> list:
    """``measure(env_id)`` for each task, each row printed as it comes, all written to ``json_out`` (if given) with
    their provenance and the script's arguments."""
    rows = []
    for env_id in env_ids:
        rows.append(measure(env_id))
        print(json.dumps(rows[-1]), flush=True)
    if json_out:
        with open(json_out, "w") as f:
            json.dump(dict(provenance(command), args=vars(args) | dict(env_ids=env_ids), rows=rows), f, indent=1)
    return rows
