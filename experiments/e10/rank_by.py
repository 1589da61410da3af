"""Does ranking the decision by its tail serve a better tail? ``--rank-by cvar10`` against
``mean`` on finished runs, each rule applied to the run's own decision episodes, each winner
judged on report episodes no decision saw.

    .venv/bin/python experiments/e10/rank_by.py RESULTS.json ... [--out experiments/e10/rank_by.json]

Each RESULTS.json is an ``experiments/evaluate_runs.py`` document of a SEERL run with a decision
table. The rule is the decision's own (``trainer.selection.decision``): the candidate with the
best ``seerl.tail.rank_value`` over its D decision episodes wins, ties to the earlier. Nothing is
tuned, so every run reports. Per run: both winners, and each winner's report mean and report
CVaR10 (the mean of the worst 10 of 100 report episodes). Over runs: the paired difference
(cvar10's winner minus mean's) of each, its mean with a seeded 95 % bootstrap interval, and how
often each rule's winner has the better report tail.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import numpy as np

from seerl.atomic import write_json_atomic
from seerl.tail import cvar, rank_value

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from e10_labels import candidate_label  # noqa: E402

BOOTSTRAP = 20_000


def winner(candidates: list[dict], rank_by: str) -> dict:
    """The decision's winner under ``rank_by`` over each candidate's decision episodes."""
    best, best_value = candidates[0], rank_value(candidates[0]["returns"], rank_by)
    for row in candidates[1:]:
        value = rank_value(row["returns"], rank_by)
        if value > best_value:
            best, best_value = row, value
    return best


def run_row(doc: dict) -> dict:
    candidates = [c for c in doc["decision"]["candidates"] if candidate_label(c["name"], doc)]
    picks = {rule: winner(candidates, rule)["name"] for rule in ("mean", "cvar10")}
    report = {}
    for rule, name in picks.items():
        returns = doc["returns"][candidate_label(name, doc)]
        report[rule] = {"winner": name, "report_mean": statistics.fmean(returns),
                        "report_cvar10": cvar(returns)}  # fmt: skip
    recorded = doc["decision"]["winner"]["name"]
    return {
        "run": doc["run"],
        "decision_rank_by": doc["decision"].get("rank_by", "mean"),
        "served": recorded,
        "same_winner": picks["mean"] == picks["cvar10"],
        **report,
        "report_episodes": len(doc["returns"][candidate_label(recorded, doc)]),
    }


def paired(rows: list[dict], key: str, seed: int = 0) -> dict:
    diffs = np.array([r["cvar10"][key] - r["mean"][key] for r in rows])
    rng = np.random.default_rng(seed)
    means = rng.choice(diffs, size=(BOOTSTRAP, diffs.size), replace=True).mean(axis=1)
    lo, hi = np.quantile(means, [0.025, 0.975])
    return {
        "mean": float(diffs.mean()),
        "ci95": [float(lo), float(hi)],
        "cvar10_better": int((diffs > 0).sum()),
        "mean_better": int((diffs < 0).sum()),
        "equal": int((diffs == 0).sum()),
        "runs": int(diffs.size),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", nargs="+", type=Path, help="evaluate_runs.py run JSON files")
    parser.add_argument("--out", type=Path, default=None, help="write the rows and totals here")
    args = parser.parse_args(argv)
    rows = []
    for path in args.results:
        doc = json.loads(path.read_text())
        if (doc.get("decision") or {}).get("candidates"):
            rows.append(run_row(doc))
    print("| run | mean's winner: report mean / CVaR10 | cvar10's winner: report mean / CVaR10 |")
    print("|---|---|---|")
    for r in rows:
        cells = [
            f"{r[k]['winner']}: {r[k]['report_mean']:.1f} / {r[k]['report_cvar10']:.1f}"
            for k in ("mean", "cvar10")
        ]
        print(f"| {r['run']} | {cells[0]} | {cells[1]}{' (same)' if r['same_winner'] else ''} |")
    envs = sorted({r["run"].split("__")[0] for r in rows})
    totals: dict[str, dict] = {}
    for env in [*envs, "all"]:  # the means only within one env: the scales differ
        group = [r for r in rows if env == "all" or r["run"].startswith(f"{env}__")]
        totals[env] = {key: paired(group, key) for key in ("report_cvar10", "report_mean")}
        for key, t in totals[env].items():
            mean = "" if env == "all" else (
                f"{t['mean']:+.1f} [{t['ci95'][0]:+.1f}, {t['ci95'][1]:+.1f}]; "
            )  # fmt: skip
            print(
                f"{env}, {key}, cvar10's winner minus mean's over {t['runs']} runs: {mean}"
                f"cvar10's better on {t['cvar10_better']}, mean's on {t['mean_better']}, "
                f"equal on {t['equal']}"
            )
    if args.out is not None:
        write_json_atomic(args.out, {"rows": rows, "paired": totals, "bootstrap": BOOTSTRAP})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
