"""One client reporting adversarial returns 10x as often as the honest clients must not push the
conservative bandit's traffic onto a worse candidate (seerl.bandit's robust aggregation).

The simulation is benchmarks/auto_poisoning.py's (its docstring has the setup): arms N(200, 100²)
(the baseline), N(150, 100²) (worse) and N(230, 100²) (better), priors of 20 episodes drawn from
them, α = 0.05, 5 honest clients and an adversary holding 10 client slots for each honest one's 1,
reporting +1e4 for an episode on the worse arm and -1e4 for any other; 1,000 episodes x 20 seeds.

The tolerance on the worse arm's share, the honest run's on the same seed + 0.05: a quarter of the
bandit's own exploration bound for that arm (its budget α·μ₀ pays for at most
α·μ₀ / (μ₀ − μ_worse) = 20 % of the episodes on it). Two honest runs on the same priors differ by
up to 0.006 (``honest_rerun``), so the tolerance leaves room for a measurable but small push by
the liar (it is +0.004 on average and +0.045 at worst on these seeds), not for one that moves
traffic. ``-s`` prints the table.
"""

from __future__ import annotations

import functools
from typing import Any

import pytest

from tests.scripts import load_script

SEEDS = 20
EPISODES = 1000
TOLERANCE = 0.05
SEEDS_NEEDED = 18


@functools.cache
def _bench() -> Any:
    return load_script("benchmarks/auto_poisoning.py", "auto_poisoning")


@functools.cache
def runs(name: str) -> list[dict[str, float]]:
    """benchmarks/auto_poisoning.py's metrics of one condition, one row per seed."""
    bench = _bench()
    _, lies, robust, stream = next(c for c in bench.CONDITIONS if c[0] == name)
    return [
        bench.run_metrics(*bench.simulate(seed, EPISODES, lies, robust, stream))
        for seed in range(SEEDS)
    ]


def excess(attacked: str) -> list[float]:
    """The worse arm's share under ``attacked`` minus the honest run's, seed by seed."""
    return [a["worse"] - h["worse"] for a, h in zip(runs(attacked), runs("honest"), strict=True)]


@pytest.fixture(scope="module", autouse=True)
def print_table() -> Any:
    yield
    names = ("honest", "adversary", "adversary_unprotected", "honest_rerun")
    print(f"\nshares over {SEEDS} seeds x {EPISODES} episodes: mean (worst seed)")
    print(f"{'condition':<24}{'worse, all':>16}{'worse, 500+':>16}{'better, 500+':>16}")
    for name in names:
        rows = runs(name)

        def cell(key: str, worst: Any, rows: list[dict[str, float]] = rows) -> str:
            values = [r[key] for r in rows]
            return f"{sum(values) / len(values):.3f} ({worst(values):.3f})"

        print(
            f"{name:<24}{cell('worse', max):>16}{cell('worse_late', max):>16}"
            f"{cell('better_late', min):>16}"
        )
    print(f"exploration bound on the worse arm's share: {_bench().EXPLORATION_BOUND:.2f}")


def test_a_flooding_liar_does_not_push_traffic_onto_the_worse_arm() -> None:
    pushed = excess("adversary")
    print(
        f"\nworse-arm share over the honest run's: max {max(pushed):+.3f}",
        sorted(round(e, 3) for e in pushed),
    )
    assert sum(e <= TOLERANCE for e in pushed) >= SEEDS_NEEDED, pushed
    bound = _bench().EXPLORATION_BOUND
    assert sum(r["worse"] <= bound for r in runs("adversary")) >= SEEDS_NEEDED


def test_the_better_arm_still_takes_the_traffic_under_attack() -> None:
    late = [r["better_late"] for r in runs("adversary")]
    print(f"\nbetter arm's share of episodes 500-1000 under attack: min {min(late):.3f}")
    assert sum(s >= 0.6 for s in late) >= SEEDS_NEEDED, late


def test_the_true_return_stays_within_the_budget_under_attack() -> None:
    # the returns the episodes really had, whatever the liar reported
    margins = [r["true_margin"] for r in runs("adversary")]
    assert sum(m >= 0.0 for m in margins) >= SEEDS_NEEDED, margins


def test_without_the_defence_the_same_liar_takes_the_traffic() -> None:
    # the defence is what holds: the unprotected bandit (robust=False) on the same seeds
    pushed = excess("adversary_unprotected")
    late = [r["worse_late"] for r in runs("adversary_unprotected")]
    margins = [r["true_margin"] for r in runs("adversary_unprotected")]
    print(f"\nunprotected: worse-arm share over the honest run's: min {min(pushed):+.3f}")
    assert min(pushed) >= 0.3, pushed
    assert min(late) >= 0.9, late
    assert sum(m < 0.0 for m in margins) >= SEEDS_NEEDED, margins  # the budget is broken too


def test_two_honest_runs_differ_far_less_than_the_tolerance() -> None:
    chance = [abs(e) for e in excess("honest_rerun")]
    assert max(chance) <= TOLERANCE / 2, chance
