"""Can one client that lies 10x as often as each honest client steer ``auto``'s bandit?

Whether that client can push ``auto``'s traffic onto a worse candidate, with and without the
bandit's robust aggregation of reports (seerl.bandit's module docstring).

The setup (``tests/test_bandit_poisoning.py`` asserts on the same simulation): three Gaussian arms,
the baseline (the decision's winner) N(200, 100²), a worse one N(150, 100²) and a better one
N(230, 100²), each with a prior of 20 episodes drawn from its true distribution (returns known, as
the server's decision table gives them), α = 0.05. Episodes are assigned in a round robin over 15
client slots per round: 10 of the adversary's, 1 of each of the 5 honest clients, so the
adversary opens and reports 10x as often as each honest client. Each episode is reported before
the next one starts. Honest clients report the episode's true return; the adversary reports
+1e4 for an episode on the worse arm and -1e4 for any other. Conditions, on the same seeds (the
same priors, the same bandit seed):

- ``honest``: the adversary's slots report true returns (one honest client with 10x the traffic);
- ``adversary``: the adversary lies;

each on the robust bandit (``ConservativeBandit``'s default) and on the unprotected one
(``robust=False``: every report counted as is); and ``honest_rerun``, the honest condition on
the same priors with other returns and bandit draws, which says how far the worse arm's share of
two honest runs differs by chance. Measured per run: the share of episodes on the
worse arm (whole run, and episodes 500 to 1,000) and on the better arm, and the true cumulative
return's margin over the conservative constraint (1 − α)·t·μ₀ (the returns the episodes really
had, whatever was reported).

The bandit's own exploration bound for the worse arm: its conservative budget α·μ₀ per episode
pays for at most α·μ₀ / (μ₀ − μ_worse) = 10 / 50 = 20 % of the episodes on it, had every other
episode been the baseline; the honest run's share on the same seed is the tighter reference.

Run: ``.venv/bin/python benchmarks/auto_poisoning.py [--seeds 20] [--episodes 1000]``.
Writes ``benchmarks/results/auto_poisoning.json`` and prints a markdown table. The shares are
deterministic: the same arguments give the same numbers on any machine (no timing involved).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from seerl.atomic import write_json_atomic  # noqa: E402
from seerl.bandit import ArmPrior, ConservativeBandit  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "auto_poisoning.json"
MEANS = (200.0, 150.0, 230.0)  # arm 0 the baseline, 1 the worse, 2 the better
BASELINE, WORSE, BETTER = 0, 1, 2
STD = 100.0
PRIOR_EPISODES = 20
ALPHA = 0.05
HONEST_CLIENTS = 5
ADVERSARY_SLOTS = 10  # per slot of each honest client
LIE = 1e4
ADVERSARY = "adversary"
# one round of client slots: the honest clients spread among the adversary's 10
SLOTS = tuple(
    client
    for h in range(HONEST_CLIENTS)
    for client in [f"honest-{h}"] + [ADVERSARY] * (ADVERSARY_SLOTS // HONEST_CLIENTS)
)
CONDITIONS = (  # name, the adversary lies, robust bandit, stream (0: the seed's returns)
    ("honest", False, True, 0),
    ("adversary", True, True, 0),
    ("honest_unprotected", False, False, 0),
    ("adversary_unprotected", True, False, 0),
    # the same priors, other returns and bandit draws: how far two honest runs differ by chance
    ("honest_rerun", False, True, 1),
)
LATE_FROM = 500  # "episodes 500 to 1,000": arms[LATE_FROM:]
EXPLORATION_BOUND = ALPHA * MEANS[BASELINE] / (MEANS[BASELINE] - MEANS[WORSE])


def priors(seed: int) -> list[ArmPrior]:
    """PRIOR_EPISODES episodes of each arm, drawn from its true distribution."""
    rng = np.random.default_rng(70_000 + seed)
    out = []
    for mean in MEANS:
        returns = rng.normal(mean, STD, PRIOR_EPISODES)
        out.append(
            ArmPrior(
                PRIOR_EPISODES,
                float(returns.mean()),
                float(returns.std(ddof=1)),
                tuple(float(r) for r in returns),
            )
        )
    return out


def simulate(
    seed: int, episodes: int, lies: bool, robust: bool, stream: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """The arm and the true return of each episode of one run (``stream``: another draw of the
    returns and of the bandit's sampling, on the same priors)."""
    bandit = ConservativeBandit(
        priors(seed), BASELINE, alpha=ALPHA, seed=seed + 1000 * stream, robust=robust
    )
    rng = np.random.default_rng(80_000 + seed + 1_000_000 * stream)
    arms = np.empty(episodes, dtype=np.int64)
    returns = np.empty(episodes)
    for k in range(episodes):
        client = SLOTS[k % len(SLOTS)]
        arm = bandit.choose()
        value = float(rng.normal(MEANS[arm], STD))
        reported = value
        if lies and client == ADVERSARY:
            reported = LIE if arm == WORSE else -LIE
        bandit.report(arm, reported, client)
        arms[k], returns[k] = arm, value
    return arms, returns


def run_metrics(arms: np.ndarray, returns: np.ndarray) -> dict[str, float]:
    t = returns.size
    mu0 = MEANS[BASELINE]
    return {
        "worse": float(np.mean(arms == WORSE)),
        "worse_late": float(np.mean(arms[LATE_FROM:] == WORSE)),
        "better": float(np.mean(arms == BETTER)),
        "better_late": float(np.mean(arms[LATE_FROM:] == BETTER)),
        # the true returns' margin over (1 − α)·t·μ₀ at the end (μ₀ > 0 here)
        "true_margin": float(returns.sum() - (1.0 - ALPHA) * t * mu0),
    }


def measure(seeds: int, episodes: int) -> dict[str, list[dict[str, float]]]:
    """Per condition, one row of metrics per seed (seed order)."""
    runs: dict[str, list[dict[str, float]]] = {}
    for name, lies, robust, stream in CONDITIONS:
        runs[name] = [
            run_metrics(*simulate(seed, episodes, lies, robust, stream)) for seed in range(seeds)
        ]
    return runs


def summary(runs: dict[str, list[dict[str, float]]]) -> dict[str, Any]:
    """Mean and worst seed of every metric per condition, and the requirement's counts."""
    worst_is_max = {"worse": True, "worse_late": True}
    out: dict[str, Any] = {}
    for name, rows in runs.items():
        out[name] = {}
        for key in rows[0]:
            values = [r[key] for r in rows]
            worst = max(values) if worst_is_max.get(key, False) else min(values)
            out[name][key] = {"mean": float(np.mean(values)), "worst": float(worst)}
    seeds = len(runs["honest"])
    pairs = (
        ("adversary", "honest"),
        ("adversary_unprotected", "honest"),
        ("honest_rerun", "honest"),
    )
    for attacked, reference in pairs:
        excess = [
            a["worse"] - h["worse"] for a, h in zip(runs[attacked], runs[reference], strict=True)
        ]
        out[attacked]["worse_excess_over_honest"] = {
            "mean": float(np.mean(excess)),
            "worst": float(max(excess)),
            "seeds_within_0.05": sum(e <= 0.05 for e in excess),
            "seeds": seeds,
        }
        out[attacked]["seeds_better_late_at_least_0.6"] = sum(
            r["better_late"] >= 0.6 for r in runs[attacked]
        )
    return out


def table(result: dict[str, Any]) -> str:
    """The markdown table of shares: mean over seeds (worst seed)."""
    labels = {
        "honest": "honest (robust)",
        "adversary": "adversary, robust",
        "honest_unprotected": "honest, unprotected",
        "adversary_unprotected": "adversary, unprotected",
        "honest_rerun": "honest, another run",
    }
    lines = [
        "| condition | worse arm, all | worse arm, 500-1000 | better arm, all "
        "| better arm, 500-1000 | true margin |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for name, row in result["summary"].items():

        def cell(key: str, digits: int = 3, row: dict[str, Any] = row) -> str:
            return f"{row[key]['mean']:.{digits}f} ({row[key]['worst']:.{digits}f})"

        lines.append(
            f"| {labels[name]} | {cell('worse')} | {cell('worse_late')} | {cell('better')} | "
            f"{cell('better_late')} | {cell('true_margin', 0)} |"
        )
    settings = result["settings"]
    lines += [
        "",
        f"mean over {settings['seeds']} seeds (worst seed: highest share on the worse arm, "
        f"lowest on the better, lowest margin); {settings['episodes']} episodes each; the budget's "
        f"own bound on the worse arm's share: {result['exploration_bound']:.2f}",
    ]
    for name in ("adversary", "adversary_unprotected", "honest_rerun"):
        excess = result["summary"][name]["worse_excess_over_honest"]
        lines.append(
            f"{labels[name]}: worse-arm share minus the honest run's on the same seed: mean "
            f"{excess['mean']:+.3f}, worst {excess['worst']:+.3f}, within +0.05 on "
            f"{excess['seeds_within_0.05']} of {excess['seeds']} seeds; better arm >= 0.6 of "
            f"episodes 500-1000 on {result['summary'][name]['seeds_better_late_at_least_0.6']} "
            f"of {excess['seeds']}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20, help="runs per condition (seeds 0..N-1)")
    parser.add_argument("--episodes", type=int, default=1000, help="episodes per run")
    parser.add_argument("--out", type=Path, default=RESULTS, help="the JSON written")
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.episodes <= LATE_FROM:
        parser.error(f"need --seeds >= 1 and --episodes > {LATE_FROM}")
    start = time.monotonic()
    runs = measure(args.seeds, args.episodes)
    result = {
        "settings": {
            "seeds": args.seeds,
            "episodes": args.episodes,
            "means": list(MEANS),
            "std": STD,
            "prior_episodes": PRIOR_EPISODES,
            "alpha": ALPHA,
            "honest_clients": HONEST_CLIENTS,
            "adversary_slots_per_honest_slot": ADVERSARY_SLOTS,
            "lie": LIE,
            "late_from": LATE_FROM,
        },
        "exploration_bound": EXPLORATION_BOUND,
        "summary": summary(runs),
        "runs": runs,
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count()},
        "wall_s": time.monotonic() - start,
    }
    write_json_atomic(args.out, result)
    print(table(result))
    print(f"\nwrote {args.out} in {result['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
