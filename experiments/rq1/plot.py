"""Bar plot of the RQ1 CartPole comparison: per seed, SEERL's ensemble, its last snapshot, plain, B1.

Reads the grid's ``summary.json`` from SUMMARY_DIR (the ``--out`` of ``seerl experiment``) and the
``members_seed*.json`` that ``evaluate_members.sh`` wrote next to this file; writes
``results.png`` next to this file. Bars: mean over seeds; error bars: sample std (n - 1).

    .venv/bin/python experiments/rq1/plot.py runs/rq1-cartpole   # after the grid and the evaluation
    .venv/bin/python experiments/rq1/plot.py experiments/rq1     # from the committed copy
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

HERE = Path(__file__).parent
SEEDS = (0, 1, 2)


def read_json(path: Path) -> dict:
    if not path.is_file():
        raise SystemExit(f"error: {path} not found; run the reproduce commands in {HERE}/README.md")
    return json.loads(path.read_text())


def collect(summary_dir: Path) -> dict[str, list[float]]:
    """Per bar, the per-seed evaluation returns (grid summary + per-member evaluation)."""
    summary = read_json(summary_dir / "summary.json")
    per_seed = {row["method"]: row["per_seed"] for row in summary["rows"]}
    missing = {"seerl", "plain", "b1"} - set(per_seed)
    if missing:
        raise SystemExit(f"error: {summary_dir / 'summary.json'} has no rows for {sorted(missing)}")
    last, vote = [], []
    for seed in SEEDS:
        results = read_json(HERE / f"members_seed{seed}.json")["results"]
        by_name = {r["name"]: r for r in results}
        vote.append(by_name["majority_vote"]["mean_return"])
        last.append(next(r for r in results if r["kind"] == "last_snapshot")["mean_return"])
    return {
        "SEERL ensemble\n(m=3, majority vote)": vote,
        "SEERL last snapshot\n(same run)": last,
        "plain A2C\n(constant lr)": per_seed["plain"],
        "B1\n(5 independent runs)": per_seed["b1"],
    }


def plot(bars: dict[str, list[float]], out: Path) -> None:
    fig, ax = plt.subplots(figsize=(8, 4.5))
    names = list(bars)
    means = [statistics.fmean(v) for v in bars.values()]
    stds = [statistics.stdev(v) for v in bars.values()]  # sample std, as in the README's table
    ax.bar(
        names,
        means,
        yerr=stds,
        capsize=6,
        color=["tab:blue", "tab:gray", "tab:orange", "tab:green"],
    )
    for i, values in enumerate(bars.values()):
        ax.scatter([i] * len(values), values, color="black", zorder=3, s=14)
    ax.set_ylabel("evaluation return (20 episodes)\nmean ± sample std over 3 seeds")
    ax.set_title("CartPole-v1, A2C, T = 100k env steps (dots: seeds)")
    ax.set_ylim(0, 620)  # room for the error bars above the 500 cap
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "summary_dir",
        nargs="?",
        default="runs/rq1-cartpole",
        help="directory holding the grid's summary.json (default: runs/rq1-cartpole)",
    )
    args = parser.parse_args(argv)
    out = HERE / "results.png"
    plot(collect(Path(args.summary_dir)), out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
