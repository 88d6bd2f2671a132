"""The DAgger results page: each run's rounds, its best round tested on unseen seeds, the policy shipped.

For each DAgger run directory: the round whose evaluation (seeds ``seed + 10000 + i``) was highest is picked, and
its checkpoint is tested anew on ``--test-episodes`` seeds ``seed + 20000 + i``, which neither the rounds nor the
pick saw, so the tested rate is not inflated by the pick. With ``--ship DIR`` the picked checkpoint is copied to
``DIR/<env id>.pt``. Writes the raw results (JSON) and the page's table (Markdown).

    python baselines/imitation_results.py --runs runs/*dagger* --json-out docs/results/imitation/dagger.json \
        --markdown-out docs/results/imitation/dagger.md --ship policies
"""

import csv
import json
import shutil
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Optional

import numpy as np
from provenance import provenance

from asymdex_ms import cli, ppo


@dataclass
class Args:
    runs: list = field(default_factory=list)
    """DAgger run directories"""
    test_episodes: int = 50
    json_out: Optional[str] = None
    markdown_out: Optional[str] = None
    ship: Optional[str] = None
    """copy each run's picked checkpoint here as <env id>.pt"""


def wilson(successes: int, n: int, z: float = 1.96) -> tuple:
    """The 95% Wilson interval of a success rate."""
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def test_run(run: Path, episodes: int) -> dict:
    rows = list(csv.DictReader(open(run / "dagger.csv")))
    if not rows:
        raise cli.UserError(f"{run} has no finished round")
    best = max(rows, key=lambda r: (float(r["success_rate"]), -int(r["labelled_steps"])))
    checkpoint = run / "checkpoints" / f"round_{best['round']}.pt"
    agent, args = ppo.load_agent(checkpoint)
    tested = ppo.evaluate(replace(args, seed=args.seed + 10_000), agent, episodes)  # seeds seed + 20000 + i
    wins = round(tested["success_rate"] * episodes)
    return dict(
        run=str(run),
        env_id=args.env_id,
        space=args.space,
        seed=args.seed,
        rounds=[
            {k: float(v) if k not in ("round", "episodes", "labelled_steps") else int(v) for k, v in r.items()}
            for r in rows
        ],
        picked_round=int(best["round"]),
        picked_labelled_steps=int(best["labelled_steps"]),
        picked_validation_success=float(best["success_rate"]),
        test_episodes=episodes,
        test_success=tested["success_rate"],
        test_interval=wilson(wins, episodes),
        checkpoint=str(checkpoint),
        minutes=sum(float(r["seconds"]) for r in rows) / 60,
    )


def markdown(results: list, meta: dict) -> str:
    lines = [
        f"Made by `{meta['command']}` at commit `{meta['commit']}` on {meta['date']} ({meta['machine']}).",
        "",
        "| task | space | seed | success per round (validation, 50 episodes) | picked round (labelled steps) | "
        "test success, 50 unseen seeds [95% CI] | minutes |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        curve = " ".join(f"{row['success_rate']:.2f}" for row in r["rounds"])
        low, high = r["test_interval"]
        lines.append(
            f"| {r['env_id']} | {r['space']} | {r['seed']} | {curve} | {r['picked_round']} "
            f"({r['picked_labelled_steps']:,}) | {r['test_success']:.2f} [{low:.2f}, {high:.2f}] | {r['minutes']:.0f} |"
        )
    return "\n".join(lines) + "\n"


def main(args: Args) -> list:
    runs = [Path(r) for r in args.runs]
    missing = [str(r) for r in runs if not (r / "dagger.csv").is_file()]
    if not runs or missing:
        raise cli.UserError(f"give DAgger run directories (with dagger.csv); not runs: {missing or 'none given'}")
    for out in (args.json_out, args.markdown_out):
        if out:
            cli.check_writable(out)
    results = []
    for run in runs:
        results.append(test_run(run, args.test_episodes))
        print(json.dumps({k: v for k, v in results[-1].items() if k != "rounds"}), flush=True)
        if args.ship:
            Path(args.ship).mkdir(parents=True, exist_ok=True)
            shutil.copyfile(results[-1]["checkpoint"], Path(args.ship) / f"{results[-1]['env_id']}.pt")
    meta = provenance("python baselines/imitation_results.py " + " ".join(args.runs))
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(dict(meta, results=results), indent=1))
    if args.markdown_out:
        Path(args.markdown_out).write_text(markdown(results, meta))
    return results


if __name__ == "__main__":
    cli.run(main, Args, prog="python baselines/imitation_results.py", description=__doc__)
