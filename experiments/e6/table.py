"""E6's table and figure: SEERL(A2C) on LunarLander-v3 with one setting changed (M or alpha0).

    .venv/bin/python experiments/e6/table.py      # writes experiments/e6/summary.{md,json}, ablations.png

Reads ``experiments/e6/results/e6-<grid>/*.json`` (``experiments/evaluate_runs.py`` output) and,
for the default setting (M = 5, alpha0 = 1 x 8.3e-4), E1's seerl runs of the same seeds
(``experiments/e1/results``). Per setting: the mean over seeds of each run's mean return of the
ensemble (majority vote), the best member and the last snapshot, with the sample std over seeds.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from summarize import load_results, policy_values  # noqa: E402

from seerl.atomic import write_text_atomic  # noqa: E402

SETTINGS = [  # (label, axis, value, results directory)
    ("M = 3", "M", 3, "e6-m3"),
    ("M = 5 (E1)", "M", 5, None),
    ("M = 7", "M", 7, "e6-m7"),
    ("M = 9", "M", 9, "e6-m9"),
    ("alpha0 = 0.5x", "alpha0", 0.5, "e6-alpha0_5"),
    ("alpha0 = 1x (E1)", "alpha0", 1.0, None),
    ("alpha0 = 2x", "alpha0", 2.0, "e6-alpha2"),
    ("alpha0 = 4x", "alpha0", 4.0, "e6-alpha4"),
]
POLICIES = ("ensemble/majority_vote", "best member", "last snapshot")


def runs_of(directory: str | None, seeds: set[int]) -> list[dict]:
    if directory is None:
        docs = load_results([HERE.parent / "e1" / "results"])
        docs = [d for d in docs if d["spec"]["method"] == "seerl"]
    else:
        path = HERE / "results" / directory
        docs = load_results([path]) if path.is_dir() else []
    return [d for d in docs if d["spec"]["seed"] in seeds]


def main(argv: list[str] | None = None) -> int:
    argparse.ArgumentParser(
        description="E6's table and figure from experiments/e6/results and E1's default runs: "
        "writes experiments/e6/summary.md, summary.json and ablations.png"
    ).parse_args(argv)
    seeds = {0, 1, 2}
    rows = []
    for label, axis, value, directory in SETTINGS:
        docs = sorted(runs_of(directory, seeds), key=lambda d: d["spec"]["seed"])
        row: dict = {"setting": label, "axis": axis, "value": value, "seeds": []}
        row["seeds"] = [d["spec"]["seed"] for d in docs]
        for policy in POLICIES:
            values = [policy_values(d)[policy] for d in docs if policy in policy_values(d)]
            row[policy] = {
                "mean": statistics.fmean(values) if values else None,
                "std": statistics.stdev(values) if len(values) > 1 else None,
                "per_seed": values,
            }
        rows.append(row)
    lines = [
        "| setting | seeds | ensemble (majority vote) | best member | last snapshot |",
        "|---|---|---:|---:|---:|",
    ]
    for row in rows:
        cells = []
        for policy in POLICIES:
            cell = row[policy]
            if cell["mean"] is None:
                cells.append("not run")
            elif cell["std"] is None:
                cells.append(f"{cell['mean']:.1f}")
            else:
                cells.append(f"{cell['mean']:.1f} ± {cell['std']:.1f}")
        seeds_text = ",".join(map(str, row["seeds"])) or "—"
        lines.append(f"| {row['setting']} | {seeds_text} | " + " | ".join(cells) + " |")
    table = "\n".join(lines) + "\n"
    for name, text in (("summary.md", table), ("summary.json", json.dumps(rows, indent=1) + "\n")):
        write_text_atomic(HERE / name, text)
    plot(rows, HERE / "ablations.png")
    print(table)
    return 0


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5), sharey=True)
    for ax, axis in zip(axes, ("M", "alpha0"), strict=True):
        part = [r for r in rows if r["axis"] == axis and r[POLICIES[0]]["mean"] is not None]
        for policy, marker in zip(POLICIES, ("o", "s", "^"), strict=True):
            xs = [r["value"] for r in part if r[policy]["mean"] is not None]
            ys = [r[policy]["mean"] for r in part if r[policy]["mean"] is not None]
            es = [r[policy]["std"] or 0.0 for r in part if r[policy]["mean"] is not None]
            ax.errorbar(xs, ys, yerr=es, marker=marker, capsize=3, label=policy)
        ax.set_xlabel("M (cycles)" if axis == "M" else "alpha0 / 8.3e-4")
        if axis == "alpha0":
            ax.set_xscale("log", base=2)
    axes[0].set_ylabel("return (mean ± std over seeds)")
    axes[0].legend(fontsize=7)
    fig.suptitle("SEERL(A2C), LunarLander-v3, T = 500k")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
