"""Plot training curves (return and success) of runs side by side, from their progress.csv, and the deterministic
evaluations during training (``--eval-freq``) from their eval.csv where there is one.

python baselines/plot_learning.py runs/learn_asymdex runs/learn_sym --out docs/results/learning/learning_Switch-v1.png
"""

import csv
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import tyro  # noqa: E402


@dataclass
class Args:
    runs: tyro.conf.Positional[tuple[str, ...]]
    """run directories (each with a progress.csv)"""
    out: Path = Path("docs/results/learning/learning.png")
    smooth: int = 10
    """moving-average window, in logged updates with finished episodes"""


def curve(run: Path, key: str, smooth: int):
    rows = [r for r in csv.DictReader(Path(run / "progress.csv").read_text().splitlines()) if r[key] != ""]
    steps = np.array([float(r["global_step"]) for r in rows])
    values = np.array([float(r[key]) for r in rows])
    k = max(1, min(smooth, len(values)))
    return steps[k - 1 :], np.convolve(values, np.ones(k) / k, mode="valid")


def evaluations(run: Path):
    """(env steps, success rates) of the evaluations during training; empty for a run without ``--eval-freq``."""
    rows = list(csv.DictReader(Path(run / "eval.csv").read_text().splitlines())) if (run / "eval.csv").exists() else []
    return [float(r["global_step"]) for r in rows], [float(r["success_rate"]) for r in rows]


def main(args: Args):
    runs = list(map(Path, args.runs))
    evaluated = any(evaluations(run)[0] for run in runs)
    fig, axes = plt.subplots(1, 3 if evaluated else 2, figsize=(15 if evaluated else 10, 3.5))
    for run in runs:
        for ax, key in zip(axes, ("return", "success_once"), strict=True):
            ax.plot(*curve(run, key, args.smooth), label=run.name)
            ax.set_title(f"rollout {key} (moving mean, {args.smooth} updates)")
        if evaluated and evaluations(run)[0]:
            axes[2].plot(*evaluations(run), marker="o", label=run.name)
            axes[2].set_title("deterministic evaluation: success rate")
    for ax in axes:
        ax.set_xlabel("env steps")
    axes[0].legend()
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main(tyro.cli(Args))
