"""E10's table: per bundle, what the auto fleet served against the decision's winner and the
oracle best candidate (both from 100 report episodes each, ``experiments/evaluate_runs.py``).

    .venv/bin/python experiments/e10/summarize.py [--fleet experiments/e10/results/fleet*.json]

Prints a markdown table and writes ``experiments/e10/summary.json``. Per bundle:
- the share of auto episodes on each candidate after 200, 500 and 1,000 episodes (cumulative);
- auto's mean reported return over episodes 500-1,000 beside the decision's winner's and the
  oracle best candidate's report means;
- the regret against the oracle over all episodes: sum of (oracle mean - the served candidate's
  report mean), the candidate's own noise left out.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from e10_labels import candidate_label  # noqa: E402


def bundle_row(fleet: dict, results: Path) -> dict:
    run = Path(fleet["bundle"]).parent.name
    doc = json.loads((results / f"{run}.json").read_text())
    served = [c for c, _ in fleet["episodes"]]
    returns = [r for _, r in fleet["episodes"]]
    decision = [c["name"] for c in doc["decision"]["candidates"]]
    every = {n: doc["mean"][candidate_label(n, doc)] for n in decision if candidate_label(n, doc)}
    oracle = max(every, key=lambda n: every[n])
    shares = {
        str(k): {n: served[:k].count(n) / len(served[:k]) for n in sorted(set(served[:k]))}
        for k in (200, 500, 1000)
        if len(served) >= k
    }
    late = returns[500:1000]
    return {
        "run": run,
        "winner": fleet["winner"],
        "oracle": oracle,
        "report_means": every,
        "shares": shares,
        "auto_mean_500_1000": statistics.fmean(late) if late else None,
        "winner_report_mean": every[fleet["winner"]],
        "oracle_report_mean": every[oracle],
        "regret_vs_oracle": sum(every[oracle] - every[c] for c in served),
        "regret_vs_winner": sum(every[fleet["winner"]] - every[c] for c in served),
        "margin": (fleet.get("after") or {}).get("margin"),
        # the budget's floor (docs/auto.md); fleets run before it existed had none
        "floor": (fleet.get("after") or {}).get("floor_rule") or "none",
        "episodes": len(served),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--fleet", type=Path, nargs="+", default=sorted((HERE / "results").glob("fleet*.json")),
        help="benchmarks/auto.py --fleet outputs (default: results/fleet*.json)",
    )  # fmt: skip
    parser.add_argument("--results", type=Path, default=HERE / "results")
    parser.add_argument("--out", type=Path, default=HERE / "summary.json")
    args = parser.parse_args(argv)
    fleets = [f for path in args.fleet for f in json.loads(path.read_text())["fleet"]]
    rows = [bundle_row(f, args.results) for f in fleets]
    args.out.write_text(json.dumps({"bundles": rows}, indent=1) + "\n")
    print("| run | floor | decision's winner (report mean) | oracle (report mean) | auto, "
          "episodes 500-1,000 | share on the oracle after 200 / 500 / 1,000 | regret vs oracle | "
          "vs winner | margin |\n|---|---|---|---|---:|---|---:|---:|---:|")  # fmt: skip
    for r in rows:
        share = " / ".join(f"{r['shares'][k].get(r['oracle'], 0.0):.2f}" for k in r["shares"])
        margin = "—" if r["margin"] is None else f"{r['margin']:.1f}"
        print(f"| {r['run']} | {r['floor']} | {r['winner']} ({r['winner_report_mean']:.1f}) | "
              f"{r['oracle']} ({r['oracle_report_mean']:.1f}) | {r['auto_mean_500_1000']:.1f} | "
              f"{share} | {r['regret_vs_oracle']:.0f} | {r['regret_vs_winner']:.0f} | {margin} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
