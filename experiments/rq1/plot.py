"""Bar plot of the RQ1 CartPole comparison: per seed, SEERL's ensemble, its last snapshot, plain, B1.

.venv/bin/python experiments/rq1/plot.py   # reads summary.json + members_seed*.json here
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

HERE = Path(__file__).parent


def main() -> None:
    summary = json.loads((HERE / "summary.json").read_text())
    per_seed = {row["method"]: row["per_seed"] for row in summary["rows"]}
    last, vote = [], []
    for seed in (0, 1, 2):
        results = json.loads((HERE / f"members_seed{seed}.json").read_text())["results"]
        by_name = {r["name"]: r for r in results}
        vote.append(by_name["majority_vote"]["mean_return"])
        last.append(
            next(r for r in results if r["name"].startswith("last snapshot"))["mean_return"]
        )
    bars = {
        "SEERL ensemble\n(m=3, majority vote)": vote,
        "SEERL last snapshot\n(same run)": last,
        "plain A2C\n(constant lr)": per_seed["plain"],
        "B1\n(5 independent runs)": per_seed["b1"],
    }
    fig, ax = plt.subplots(figsize=(8, 4.5))
    names = list(bars)
    means = [np.mean(v) for v in bars.values()]
    stds = [np.std(v) for v in bars.values()]
    ax.bar(
        names,
        means,
        yerr=stds,
        capsize=6,
        color=["tab:blue", "tab:gray", "tab:orange", "tab:green"],
    )
    for i, values in enumerate(bars.values()):
        ax.scatter([i] * len(values), values, color="black", zorder=3, s=14)
    ax.set_ylabel("evaluation return (20 episodes, mean ± std over 3 seeds)")
    ax.set_title("CartPole-v1, A2C, T = 100k env steps (dots: seeds)")
    ax.set_ylim(0, 520)
    fig.tight_layout()
    fig.savefig(HERE / "results.png", dpi=100)
    print(f"wrote {HERE / 'results.png'}")


if __name__ == "__main__":
    main()
