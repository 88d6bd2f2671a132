"""The imitation results: DAgger runs (each round, the best round tested on unseen seeds, the policy shipped), BC
runs and PPO runs from an imitation start beside plain ones.

For each DAgger run directory: the round whose evaluation (seeds ``seed + 10000 + i``) was highest is picked, and
its checkpoint is tested anew on ``--test-episodes`` seeds ``seed + 20000 + i``, which neither the rounds nor the
pick saw, so the tested rate is not inflated by the pick. A run's test is kept in its ``test.json`` and reused while
the pick is the same. With ``--ship DIR`` each task's asymdex run of the lowest seed has its picked checkpoint copied to
``DIR/<env id>.pt``. ``--bc`` takes ``bc.json`` files of ``python -m asymdex_ms.bc``, ``--ppo`` PPO run directories
(their ``eval.csv`` and ``config.json``). Writes the raw results (JSON) and the page's tables (Markdown).

    python baselines/imitation_results.py --runs runs/*dagger* --bc runs/*bc*/bc.json --ppo runs/ppo_* \
        --json-out docs/results/imitation/results.json --markdown-out docs/results/imitation/tables.md --ship policies
"""

import csv
import json
import shutil
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from provenance import provenance

from asymdex_ms import cli, ppo


@dataclass
class Args:
    runs: list = field(default_factory=list)
    """DAgger run directories"""
    bc: list = field(default_factory=list)
    """bc.json files"""
    ppo: list = field(default_factory=list)
    """PPO run directories (with --eval-freq)"""
    test_episodes: int = 50
    json_out: str | None = None
    markdown_out: str | None = None
    ship: str | None = None
    """copy each run's picked checkpoint here as <env id>.pt"""


def wilson(successes: int, n: int, z: float = 1.96) -> tuple:
    """The 95% Wilson interval of a success rate."""
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def run_config(run: Path) -> dict:
    """A run's config.json, or the fields that a run's default name <env>__<space>__dagger__<seed> holds."""
    if (run / "config.json").is_file():
        return json.loads((run / "config.json").read_text())
    env_id, space, kind, seed = run.name.split("__")
    if kind != "dagger":
        raise cli.UserError(f"{run} has no config.json and not a DAgger run's default name")
    return dict(env_id=env_id, space=space, seed=int(seed))


def test_run(run: Path, episodes: int) -> dict:
    rows = list(csv.DictReader(Path(run / "dagger.csv").read_text().splitlines()))
    if not rows:
        raise cli.UserError(f"{run} has no finished round")
    config = run_config(run)
    best = max(rows, key=lambda r: (float(r["success_rate"]), -int(r["labelled_steps"])))
    checkpoint = run / "checkpoints" / f"round_{best['round']}.pt"
    cache, key = run / "test.json", dict(round=int(best["round"]), episodes=episodes)
    cached = json.loads(cache.read_text()) if cache.exists() else {}
    if {k: cached.get(k) for k in key} == key:  # this round already tested on as many episodes
        tested = cached["result"]
    elif not checkpoint.is_file():
        raise cli.UserError(f"{run}: {checkpoint.name} is missing and test.json holds no test of round {best['round']}")
    else:
        agent, args = ppo.load_agent(checkpoint)
        tested = ppo.evaluate(replace(args, seed=args.seed + 10_000), agent, episodes)  # seeds seed + 20000 + i
        cache.write_text(json.dumps(dict(key, result=tested)))
    wins = round(tested["success_rate"] * episodes)
    return dict(
        run=str(run),
        env_id=config["env_id"],
        space=config["space"],
        seed=config["seed"],
        rounds=[
            {k: float(v) if k not in ("round", "episodes", "labelled_steps") else int(v) for k, v in r.items()}
            for r in rows
        ],
        picked_round=int(best["round"]),
        picked_labelled_steps=int(best["labelled_steps"]),
        picked_validation_success=float(best["success_rate"]),
        labels_to_80=next((int(r["labelled_steps"]) for r in rows if float(r["success_rate"]) >= 0.8), None),
        test_episodes=episodes,
        test_success=tested["success_rate"],
        test_interval=wilson(wins, episodes),
        checkpoint=str(checkpoint) if checkpoint.is_file() else None,
        minutes=sum(float(r["seconds"]) for r in rows) / 60,
    )


def ship(results: list, folder: Path):
    """Copy each task's shipped policy to ``folder/<env id>.pt``: of its asymdex runs, the one of the lowest seed
    (the seed-1 run that the docs name), its picked round."""
    shipped = {}
    for result in sorted(results, key=lambda r: r["seed"]):
        if result["space"] == "asymdex" and result["checkpoint"] and result["env_id"] not in shipped:
            shipped[result["env_id"]] = result["checkpoint"]
    folder.mkdir(parents=True, exist_ok=True)
    for env_id, checkpoint in shipped.items():
        shutil.copyfile(checkpoint, folder / f"{env_id}.pt")


def bootstrap_mean(values: list, resamples: int = 10_000, seed: int = 0) -> tuple:
    """The mean of per-seed values and its 95% percentile-bootstrap interval (seeds resampled with replacement)."""
    values = np.asarray(values, dtype=float)
    draws = np.random.default_rng(seed).choice(values, size=(resamples, len(values))).mean(axis=1)
    return float(values.mean()), (float(np.percentile(draws, 2.5)), float(np.percentile(draws, 97.5)))


def over_seeds(results: list) -> list:
    """Per task and space with more than one seed: test success and labels to a validation success of 0.8."""
    groups = {}
    for r in results:
        groups.setdefault((r["env_id"], r["space"]), []).append(r)
    rows = []
    for (env_id, space), runs in sorted(groups.items()):
        if len(runs) < 2:
            continue
        runs = sorted(runs, key=lambda r: r["seed"])
        mean, interval = bootstrap_mean([r["test_success"] for r in runs])
        reached = [r["labels_to_80"] for r in runs if r["labels_to_80"] is not None]
        rows.append(
            dict(
                env_id=env_id,
                space=space,
                seeds=[r["seed"] for r in runs],
                test_success=[r["test_success"] for r in runs],
                test_mean=mean,
                test_interval=interval,
                labels_to_80=[r["labels_to_80"] for r in runs],
                labels_to_80_mean=float(np.mean(reached)) if len(reached) == len(runs) else None,
                largest_labelled_steps=[r["rounds"][-1]["labelled_steps"] for r in runs],
            )
        )
    return rows


def bc_row(path: Path) -> dict:
    r = json.loads(Path(path).read_text())
    wins = round(r["success_rate"] * r["episodes"])
    keep = ("env_id", "space", "num_demos", "train_samples", "inexact_share", "val_loss", "success_rate", "episodes")
    return dict({k: r[k] for k in keep}, seed=r["args"]["seed"], interval=wilson(wins, r["episodes"]), file=str(path))


def ppo_row(run: Path) -> dict:
    config = run_config(run)
    evals = list(csv.DictReader(Path(run / "eval.csv").read_text().splitlines()))
    return dict(
        run=str(run),
        env_id=config["env_id"],
        space=config["space"],
        seed=config["seed"],
        start=config.get("init_checkpoint"),
        evals=[(int(e["global_step"]), float(e["success_rate"]), int(e["episodes"])) for e in evals],
    )


def markdown(results: list, seeds: list, bcs: list, ppos: list, meta: dict) -> str:
    lines = [
        f"Made by `{meta['command']}` at commit `{meta['commit']}` on {meta['date']} ({meta['machine']}).",
        "",
        "### DAgger over seeds",
        "",
        "| task | space | seeds | test success per seed | mean [95% bootstrap CI over seeds] | "
        "labelled steps to 0.8 validation success per seed (- never, of the most labelled) |",
        "|---|---|---|---|---|---|",
    ]
    for r in seeds:
        low, high = r["test_interval"]
        per_seed = " ".join(f"{x:.2f}" for x in r["test_success"])
        labels = " ".join(
            f"{x:,}" if x is not None else f"- (of {n:,})"
            for x, n in zip(r["labels_to_80"], r["largest_labelled_steps"], strict=True)
        )
        lines.append(
            f"| {r['env_id']} | {r['space']} | {len(r['seeds'])} | {per_seed} | "
            f"{r['test_mean']:.2f} [{low:.2f}, {high:.2f}] | {labels} |"
        )
    lines += [
        "",
        "### DAgger",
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
    lines += [
        "",
        "### Behaviour cloning",
        "",
        "| task | space | demos (training steps) | inexact labels | validation MSE | success [95% CI] |",
        "|---|---|---|---|---|---|",
    ]
    for r in bcs:
        low, high = r["interval"]
        lines.append(
            f"| {r['env_id']} | {r['space']} | {r['num_demos']} ({r['train_samples']:,}) | {r['inexact_share']:.3f} | "
            f"{r['val_loss']:.4f} | {r['success_rate']:.2f} [{low:.2f}, {high:.2f}] over {r['episodes']} |"
        )
    lines += ["", "### PPO from an imitation start", "", "| task | space | seed | start | success at env steps |"]
    lines += ["|---|---|---|---|---|"]
    for r in ppos:
        curve = ", ".join(f"{rate:.2f} at {step // 1000}k" for step, rate, _ in r["evals"])
        start = Path(r["start"]).parent.parent.name if r["start"] else "none (plain PPO)"
        lines.append(f"| {r['env_id']} | {r['space']} | {r['seed']} | {start} | {curve} |")
    return "\n".join(lines) + "\n"


def main(args: Args) -> list:
    runs = [Path(r) for r in args.runs]
    missing = [str(r) for r in runs if not (r / "dagger.csv").is_file()]
    missing += [str(r) for r in args.bc if not Path(r).is_file()]
    missing += [str(r) for r in args.ppo if not (Path(r) / "eval.csv").is_file()]
    if missing:
        raise cli.UserError(f"not DAgger runs, bc.json files or PPO runs with evaluations: {missing}")
    for out in (args.json_out, args.markdown_out):
        if out:
            cli.check_writable(out)
    results = []
    for run in runs:
        results.append(test_run(run, args.test_episodes))
        print(json.dumps({k: v for k, v in results[-1].items() if k != "rounds"}), flush=True)
    if args.ship:
        ship(results, Path(args.ship))
    seeds = over_seeds(results)
    bcs, ppos = [bc_row(p) for p in args.bc], [ppo_row(Path(r)) for r in args.ppo]
    meta = provenance("python baselines/imitation_results.py (see args)")
    if args.json_out:
        Path(args.json_out).write_text(
            json.dumps(dict(meta, args=vars(args), dagger=results, dagger_over_seeds=seeds, bc=bcs, ppo=ppos), indent=1)
        )
    if args.markdown_out:
        Path(args.markdown_out).write_text(markdown(results, seeds, bcs, ppos, meta))
    return results


if __name__ == "__main__":
    cli.run(main, Args, prog="python baselines/imitation_results.py", description=__doc__)
