"""Replays ``auto``'s conservative bandit (seerl.bandit, the server's own) offline on finished
runs, to compare budget rules before a fleet runs them against a real server.

    .venv/bin/python experiments/e10/simulate.py RESULTS.json ... [--floor none worst] \
        [--episodes 1000] [--clients 4] [--repeats 20] [--out experiments/e10/simulated.json]

Each RESULTS.json is an ``experiments/evaluate_runs.py`` document of a SEERL run: its decision
table (the priors, exactly as ``seerl serve --default auto`` builds them) and 100 report episodes
per candidate, played on reset seeds no decision used. A simulated episode of a candidate draws
one of that candidate's report returns (with replacement). ``--clients`` episodes are in flight
at a time, reported oldest first, as a fleet of that many clients side by side.

Per run and rule, over ``--repeats`` replays (seeded): the share of episodes on the oracle best
candidate (the highest report mean) after 200 / 500 / 1,000 episodes, the mean served report
mean over episodes 500-1,000 against the winner's, the regret against the oracle, and both
margins at the end: the constraint as the issue states it, Σ R − (1 − α)·t·μ_winner, and the
floor's own, Σ (R − L) − (1 − α)·t·(μ_winner − L), μ_winner the winner's report mean.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from collections import deque
from pathlib import Path

import numpy as np

from seerl.arm_stats import decision_priors
from seerl.bandit import ConservativeBandit

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from e10_labels import candidate_label  # noqa: E402

CHECKPOINTS = (200, 500, 1000)


def replay(
    doc: dict, floor: str | None, *, episodes: int, clients: int, alpha: float, seed: int
) -> dict:
    """One replay of ``episodes`` auto episodes on the run ``doc``; see the module docstring."""
    decision = doc["decision"]
    rows = decision_priors(decision)
    names = [row["name"] for row, _ in rows]
    labels = [candidate_label(n, doc) for n in names]
    if any(label is None or label not in doc["returns"] for label in labels):
        raise ValueError(f"{doc['run']}: a decision candidate has no report episodes: {labels}")
    pools = [np.asarray(doc["returns"][label], dtype=float) for label in labels]
    means = [float(pool.mean()) for pool in pools]
    winner = names.index(decision["winner"]["name"])
    oracle = int(np.argmax(means))
    bandit = ConservativeBandit(
        [prior for _, prior in rows], winner, alpha=alpha, seed=seed, floor=floor
    )
    rng = np.random.default_rng(seed + 1)
    flying: deque[int] = deque()
    served = np.empty(episodes, dtype=np.int64)
    returns = np.empty(episodes)

    def finish(done: int) -> None:  # the oldest episode in flight reports
        arm = flying.popleft()
        value = float(rng.choice(pools[arm]))
        bandit.report(arm, value)
        served[done], returns[done] = arm, value

    for k in range(episodes):
        if len(flying) == clients:
            finish(k - clients)
        flying.append(bandit.choose())
    for k in range(episodes - len(flying), episodes):
        finish(k)
    t = np.arange(1, episodes + 1)
    mu_w = means[winner]
    floor_value = bandit.floor if bandit.floor is not None else 0.0
    lead = mu_w - floor_value if bandit.floor is not None else abs(mu_w)
    report_means = np.asarray(means)[served]
    return {
        "share_on_oracle": {
            str(c): float(np.mean(served[:c] == oracle)) for c in CHECKPOINTS if c <= episodes
        },
        "late_mean": float(report_means[500:1000].mean()) if episodes > 500 else None,
        "regret_vs_oracle": float(np.sum(means[oracle] - report_means)),
        "margin_stated": float(np.sum(returns) - (1.0 - alpha) * episodes * mu_w),
        "margin_floor": float(np.min(np.cumsum(returns) - (t * mu_w - alpha * t * max(lead, 0.0)))),
        "winner": names[winner],
        "oracle": names[oracle],
        "report_means": dict(zip(names, means, strict=True)),
        "floor": bandit.floor,
    }


def summarize_run(
    doc: dict, floor: str | None, *, episodes: int, clients: int, alpha: float, repeats: int
) -> dict:
    runs = [
        replay(doc, floor, episodes=episodes, clients=clients, alpha=alpha, seed=1000 * r)
        for r in range(repeats)
    ]
    first = runs[0]
    median = statistics.median
    return {
        "run": doc["run"],
        "floor_rule": floor or "none",
        "floor": first["floor"],
        "winner": first["winner"],
        "oracle": first["oracle"],
        "winner_report_mean": first["report_means"][first["winner"]],
        "oracle_report_mean": first["report_means"][first["oracle"]],
        "share_on_oracle_median": {
            c: median(r["share_on_oracle"][c] for r in runs) for c in first["share_on_oracle"]
        },
        "late_mean_median": None if episodes <= 500 else median(r["late_mean"] for r in runs),
        "regret_vs_oracle_median": median(r["regret_vs_oracle"] for r in runs),
        "margin_stated_min": min(r["margin_stated"] for r in runs),
        "margin_stated_below_zero": sum(r["margin_stated"] < 0.0 for r in runs),
        "margin_floor_min": min(r["margin_floor"] for r in runs),
        "repeats": repeats,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="Replay auto's conservative bandit offline on finished runs' decision "
        "tables and report episodes, one row per run and budget rule."
    )
    parser.add_argument("results", nargs="+", type=Path, help="evaluate_runs.py run JSON files")
    parser.add_argument("--floor", nargs="+", default=["none", "worst"], choices=["none", "worst"])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--clients", type=int, default=4, help="episodes in flight at a time")
    parser.add_argument("--alpha", type=float, default=0.05)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--out", type=Path, default=None, help="write the rows here as JSON")
    args = parser.parse_args(argv)
    rows = []
    print(
        "| run | floor | winner (report mean) | oracle (report mean) | late mean, median | "
        "share on the oracle after 200 / 500 / 1,000 | regret vs oracle | stated margin: min |\n"
        "|---|---|---|---|---:|---|---:|---:|"
    )
    for path in args.results:
        doc = json.loads(path.read_text())
        if not (doc.get("decision") or {}).get("candidates"):
            print(f"{path}: no decision table, skipped", file=sys.stderr)
            continue
        for rule in args.floor:
            rows.append(
                summarize_run(
                    doc, None if rule == "none" else rule, episodes=args.episodes,
                    clients=args.clients, alpha=args.alpha, repeats=args.repeats,
                )
            )  # fmt: skip
            r = rows[-1]
            late = "—" if r["late_mean_median"] is None else f"{r['late_mean_median']:.1f}"
            shares = " / ".join(f"{v:.2f}" for v in r["share_on_oracle_median"].values())
            print(
                f"| {r['run']} | {r['floor_rule']} | {r['winner']} ({r['winner_report_mean']:.1f})"
                f" | {r['oracle']} ({r['oracle_report_mean']:.1f}) | {late}"
                f" | {shares} | {r['regret_vs_oracle_median']:.0f} | {r['margin_stated_min']:.0f}"
                f" ({r['margin_stated_below_zero']}/{r['repeats']} < 0) |"
            )
    totals = {}
    for rule in args.floor:
        mine = [r for r in rows if r["floor_rule"] == rule]
        late = [r["late_mean_median"] - r["winner_report_mean"] for r in mine
                if r["late_mean_median"] is not None]  # fmt: skip
        totals[rule] = {
            "regret_vs_oracle_median_sum": sum(r["regret_vs_oracle_median"] for r in mine),
            "late_minus_winner_mean": statistics.fmean(late) if late else None,
            "runs": len(mine),
        }
        print(f"{rule}: summed median regret {totals[rule]['regret_vs_oracle_median_sum']:.0f}")
    if args.out is not None:
        payload = {
            "episodes": args.episodes, "clients": args.clients, "alpha": args.alpha,
            "repeats": args.repeats, "rows": rows, "totals": totals,
        }  # fmt: skip
        tmp = args.out.with_suffix(".tmp")
        tmp.write_text(json.dumps(payload, indent=1) + "\n")
        tmp.replace(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
