"""The conservative bandit of ``auto`` serving (seerl.bandit), simulated on Gaussian arms: its
refusals, the conservative constraint, where the traffic goes, the cvar10 ranking and the
bookkeeping of in-flight, reported and restored episodes."""

from __future__ import annotations

import functools
import json
import math
import threading
from typing import Any

import numpy as np
import pytest

from seerl.bandit import NORMAL_CVAR10, ArmPrior, ConservativeBandit

SEEDS = range(20)
EPISODES = 1000
PRIOR_EPISODES = 20
ALPHA = 0.05
BETTER = (200.0, 150.0, 230.0)  # arm 0 is the baseline, arm 2 is better
BASELINE_BEST = (200.0, 150.0, 120.0)
NEGATIVE = (-100.0, -150.0, -60.0)
NEAR_ZERO = (10.0, -100.0, 60.0)  # the winner's mean near 0, arm 2 better by 50, std 150


def drawn_prior(rng: np.random.Generator, mean: float, std: float) -> ArmPrior:
    returns = rng.normal(mean, std, PRIOR_EPISODES)
    return ArmPrior(PRIOR_EPISODES, float(returns.mean()), float(returns.std(ddof=1)))


@functools.cache
def simulate(
    means: tuple[float, ...],
    std: float,
    seed: int,
    alpha: float = ALPHA,
    floor: float | str | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The arms and returns of EPISODES episodes, each reported before the next starts, on
    Gaussian arms whose priors are PRIOR_EPISODES episodes drawn from them; arm 0 is the baseline.
    """
    rng = np.random.default_rng(10_000 + seed)
    priors = [drawn_prior(rng, mean, std) for mean in means]
    bandit = ConservativeBandit(priors, 0, alpha=alpha, seed=seed, floor=floor)
    arms = np.empty(EPISODES, dtype=np.int64)
    returns = np.empty(EPISODES)
    for k in range(EPISODES):
        arm = bandit.choose()
        value = float(rng.normal(means[arm], std))
        bandit.report(arm, value)
        arms[k], returns[k] = arm, value
    return arms, returns


def threshold(t: Any, mu0: float, alpha: float) -> Any:
    return t * mu0 - alpha * t * abs(mu0)


def worst_slack(returns: np.ndarray, mu0: float, alpha: float, std: float) -> float:
    """min over t of the cumulative return minus the budget, less 3 std √t for the noise."""
    t = np.arange(1, returns.size + 1)
    return float(np.min(np.cumsum(returns) - threshold(t, mu0, alpha) + 3.0 * std * np.sqrt(t)))


def final_margin(returns: np.ndarray, mu0: float, alpha: float) -> float:
    return float(returns.sum() - threshold(returns.size, mu0, alpha))


def check_passes(state: dict[str, Any], arm: int) -> bool:
    """The conservative check for serving ``arm`` next, recomputed from ``state()``."""
    arms = state["arms"]
    alpha = state["alpha"]
    mu0 = arms[state["baseline"]]["mean"]
    observed = state["margin"] + threshold(state["episodes"], mu0, alpha)
    pending = sum(a["in_flight"] * (mu0 if a["baseline"] else a["ci95"][0]) for a in arms)
    t = state["episodes"] + state["in_flight"] + 1
    slack = observed + pending + arms[arm]["ci95"][0] - threshold(t, mu0, alpha)
    return slack >= -1e-9 * (t * abs(mu0) + 1.0)


# --- refusals


GOOD = ArmPrior(10, 1.0, 1.0)


@pytest.mark.parametrize(
    ("priors", "kwargs", "match"),
    [
        ([], {}, "at least one arm"),
        ([GOOD], {"baseline": 1}, "baseline 1 is out of range"),
        ([GOOD], {"baseline": -1}, "baseline -1 is out of range"),
        ([GOOD], {"alpha": 1.0}, r"alpha must be in \[0, 1\)"),
        ([GOOD], {"alpha": -0.1}, r"alpha must be in \[0, 1\)"),
        ([GOOD], {"alpha": math.nan}, r"alpha must be in \[0, 1\)"),
        ([GOOD], {"rank_by": "median"}, "rank_by must be one of"),
        ([GOOD, ArmPrior(0, 1.0, 1.0)], {}, "arm 1: a prior needs at least 1 episode"),
        ([ArmPrior(5, math.inf, 1.0)], {}, "arm 0: the prior's mean and std must be finite"),
        ([ArmPrior(5, 1.0, math.nan)], {}, "arm 0: the prior's mean and std must be finite"),
        ([ArmPrior(5, 1.0, -1.0)], {}, "arm 0: the prior's std must be >= 0"),
        ([ArmPrior(3, 1.0, 1.0, (1.0, 2.0))], {}, "arm 0: the prior has 2 returns for 3 episodes"),
        ([ArmPrior(2, 1.0, 1.0, (1.0, math.nan))], {}, "returns must all be finite"),
    ],
)
def test_bad_arguments_are_refused(priors: list[ArmPrior], kwargs: dict, match: str) -> None:
    kwargs = {"baseline": 0, **kwargs}
    with pytest.raises(ValueError, match=match):
        ConservativeBandit(priors, **kwargs)


def test_bad_reports_are_refused() -> None:
    bandit = ConservativeBandit([GOOD, GOOD], 0, seed=0)
    with pytest.raises(ValueError, match="cannot report arm 1: it has no episode in flight"):
        bandit.report(1, 1.0)
    with pytest.raises(ValueError, match="cannot cancel arm 0: it has no episode in flight"):
        bandit.cancel(0)
    with pytest.raises(ValueError, match="arm 2 is out of range for 2 arms"):
        bandit.report(2, 1.0)
    with pytest.raises(ValueError, match="arm -1 is out of range for 2 arms"):
        bandit.cancel(-1)
    with pytest.raises(ValueError, match="arm 5 is out of range"):
        bandit.restore(5, 1.0)
    arm = bandit.choose()
    for value in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError, match="a return must be finite"):
            bandit.report(arm, value)
        with pytest.raises(ValueError, match="a return must be finite"):
            bandit.restore(arm, value)
    assert bandit.state()["in_flight"] == 1  # the refused reports left the episode in flight
    assert bandit.state()["episodes"] == 0


# --- the constraint and where the traffic goes


@pytest.mark.parametrize("means", [BETTER, BASELINE_BEST], ids=["better-arm", "baseline-best"])
def test_cumulative_return_stays_within_the_budget(means: tuple[float, ...]) -> None:
    slacks, margins = [], []
    for seed in SEEDS:
        _, returns = simulate(means, 100.0, seed)
        slacks.append(worst_slack(returns, means[0], ALPHA, 100.0))
        margins.append(final_margin(returns, means[0], ALPHA))
    print(f"{means}: worst slack {min(slacks):.0f}, worst final margin {min(margins):.0f}")
    assert min(slacks) >= 0.0, slacks
    assert sum(m >= 0.0 for m in margins) >= 18, margins


def test_traffic_moves_to_the_better_arm() -> None:
    shares = [float(np.mean(simulate(BETTER, 100.0, seed)[0][-500:] == 2)) for seed in SEEDS]
    print(f"share of the last 500 episodes on the 230 arm: min {min(shares):.3f}", sorted(shares))
    assert sum(s >= 0.8 for s in shares) >= 18, shares


def test_traffic_stays_on_the_best_baseline() -> None:
    shares = [float(np.mean(simulate(BASELINE_BEST, 100.0, seed)[0] == 0)) for seed in SEEDS]
    print(f"share of all episodes on the baseline: min {min(shares):.3f}", sorted(shares))
    assert sum(s >= 0.9 for s in shares) >= 18, shares


def test_negative_returns_keep_the_budget_a_loss_allowance() -> None:
    slacks, margins, shares = [], [], []
    for seed in SEEDS:
        arms, returns = simulate(NEGATIVE, 50.0, seed)
        slacks.append(worst_slack(returns, NEGATIVE[0], ALPHA, 50.0))
        margins.append(final_margin(returns, NEGATIVE[0], ALPHA))
        shares.append(float(np.mean(arms[-500:] == 2)))
    print(
        f"negative: worst slack {min(slacks):.0f}, worst final margin {min(margins):.0f}, "
        f"last-500 share on -60: min {min(shares):.3f}"
    )
    assert min(slacks) >= 0.0, slacks
    assert sum(m >= 0.0 for m in margins) >= 18, margins
    assert sum(s >= 0.8 for s in shares) >= 18, shares


def drawn_floor(means: tuple[float, ...], std: float, seed: int) -> float:
    """The lowest prior mean of simulate()'s priors: the "worst" floor it runs with."""
    rng = np.random.default_rng(10_000 + seed)
    return min(drawn_prior(rng, mean, std).mean for mean in means)


def test_the_worst_floor_lets_a_winner_near_zero_explore() -> None:
    """With the winner's mean near 0 the budget α·t·|μ̂₀| is almost nothing (E10's LunarLander
    seed 31); α of its lead over the worst candidate is in the return's own scale."""
    moved = {}
    for floor in (None, "worst"):
        shares = [
            float(np.mean(simulate(NEAR_ZERO, 150.0, seed, floor=floor)[0][-500:] == 2))
            for seed in SEEDS
        ]
        moved[floor] = sum(s >= 0.8 for s in shares)
        print(f"floor {floor}: last-500 share on the +50 arm", sorted(round(s, 3) for s in shares))
    assert moved["worst"] >= 18, moved
    assert moved[None] < moved["worst"], moved
    slacks = []
    for seed in SEEDS:
        floor = drawn_floor(NEAR_ZERO, 150.0, seed)
        _, returns = simulate(NEAR_ZERO, 150.0, seed, floor="worst")
        t = np.arange(1, returns.size + 1)
        line = (1.0 - ALPHA) * t * (NEAR_ZERO[0] - floor)  # Σ(R − L) ≥ (1 − α)·t·(μ₀ − L)
        slacks.append(float(np.min(np.cumsum(returns - floor) - line + 3.0 * 150.0 * np.sqrt(t))))
    assert min(slacks) >= 0.0, slacks


def test_the_worst_floor_does_not_care_where_zero_is() -> None:
    """Adding 1,000 to every return leaves the worst floor's choices as they were; the budget
    without a floor grows with |μ̂₀| and explores otherwise."""
    shifted = tuple(m + 1000.0 for m in NEAR_ZERO)
    same = {}
    for floor in (None, "worst"):
        same[floor] = [
            float(np.mean(
                simulate(NEAR_ZERO, 150.0, seed, floor=floor)[0]
                == simulate(shifted, 150.0, seed, floor=floor)[0]
            ))
            for seed in range(5)
        ]  # fmt: skip
    assert min(same["worst"]) >= 0.99, same
    assert min(same[None]) < 0.9, same


def test_the_floor_is_a_number_none_or_worst() -> None:
    priors = [ArmPrior(20, 5.0, 1.0), ArmPrior(20, -3.0, 1.0)]
    assert ConservativeBandit(priors, 0, floor="worst").state()["floor"] == -3.0
    assert ConservativeBandit(priors, 0, floor=-200).state()["floor"] == -200.0
    assert ConservativeBandit(priors, 0).state()["floor"] is None
    for bad in ("lowest", math.nan, True):
        with pytest.raises(ValueError, match="floor must be"):
            ConservativeBandit(priors, 0, floor=bad)


def test_a_flattering_prior_is_explored_within_the_budget() -> None:
    # Arm 1 measured 260 over 5 episodes but is really a 100 arm: Thompson sampling wants it at
    # once, its lower bound (172) is below the budget line (190), so the budget pays for it.
    # Without the check 9 of these 20 seeds break the constraint.
    slacks, plays = [], []
    for seed in SEEDS:
        rng = np.random.default_rng(seed)
        priors = [drawn_prior(rng, 200.0, 100.0), ArmPrior(5, 260.0, 100.0)]
        bandit = ConservativeBandit(priors, 0, seed=seed)
        arms, returns = [], []
        for _ in range(EPISODES):
            arm = bandit.choose()
            value = float(rng.normal((200.0, 100.0)[arm], 100.0))
            bandit.report(arm, value)
            arms.append(arm)
            returns.append(value)
        slacks.append(worst_slack(np.asarray(returns), 200.0, ALPHA, 100.0))
        plays.append(arms.count(1))
    print(f"flattering prior: slacks {sorted(slacks)[:3]}, plays of arm 1 {plays}")
    assert sum(s >= 0.0 for s in slacks) >= 18, slacks
    assert max(plays) <= 50, plays


# --- alpha = 0 and episodes in flight


def test_alpha_zero_serves_only_the_baseline_when_the_others_look_worse() -> None:
    # Worse but uncertain arms: Thompson sampling proposes them often (alpha = 0.05 serves them).
    priors = [ArmPrior(20, 200.0, 100.0), ArmPrior(5, 190.0, 100.0), ArmPrior(5, 180.0, 100.0)]
    served = {}
    for alpha in (0.0, ALPHA):
        bandit = ConservativeBandit(priors, 0, alpha=alpha, seed=1)
        arms = []
        for _ in range(300):
            arm = bandit.choose()
            bandit.report(arm, priors[arm].mean)  # no luck either way
            arms.append(arm)
        served[alpha] = sum(arm != 0 for arm in arms)
    print("non-baseline episodes by alpha:", served)
    assert served[0.0] == 0
    assert served[ALPHA] > 0


def test_alpha_zero_with_noisy_returns_serves_others_only_when_the_check_passes() -> None:
    # Realised returns above μ̂₀ are budget even at alpha = 0: the check may pass, rarely.
    counts = []
    for seed in range(5):
        rng = np.random.default_rng(seed)
        priors = [drawn_prior(rng, mean, 100.0) for mean in BASELINE_BEST]
        bandit = ConservativeBandit(priors, 0, alpha=0.0, seed=seed)
        others = 0
        for _ in range(300):
            before = bandit.state()
            arm = bandit.choose()
            if arm != 0:
                assert check_passes(before, arm)
                others += 1
            bandit.report(arm, float(rng.normal(BASELINE_BEST[arm], 100.0)))
        counts.append(others)
    print("alpha = 0, noisy returns: non-baseline episodes of 300", counts)
    assert sum(counts) <= 0.02 * 300 * len(counts)


def test_episodes_in_flight_count_against_the_budget() -> None:
    # arm 1: mean 150 but LCB 62.3, below the budget line 95: only the baseline's
    # in-flight episodes (α·μ̂₀ = 5 each) can pay for it, 32.7 per episode of arm 1.
    bandit = ConservativeBandit([ArmPrior(50, 100.0, 10.0), ArmPrior(5, 150.0, 100.0)], 0, seed=3)
    lcb = bandit.state()["arms"][1]["ci95"][0]
    arms = []
    for _ in range(50):
        before = bandit.state()
        arm = bandit.choose()
        if arm == 1:
            assert check_passes(before, arm)
        arms.append(arm)
    state = bandit.state()
    assert state["in_flight"] == 50
    assert state["episodes"] == 0
    assert state["arms"][1]["ci95"][0] == lcb  # no report: nothing moved
    others = arms.count(1)
    bound = math.floor((50 - others) * ALPHA * 100.0 / ((1 - ALPHA) * 100.0 - lcb))
    print(f"in flight: {others} of 50 episodes on arm 1, at most {bound} affordable")
    assert 1 <= others <= bound
    pending = (50 - others) * 100.0 + others * lcb
    assert pending >= threshold(50, 100.0, ALPHA)


# --- cvar10


def tailed(rng: np.random.Generator, n: int) -> np.ndarray:
    """Mean 100: 90 % of episodes around 133.3, 10 % at -200."""
    returns = rng.normal(400.0 / 3.0, 20.0, n)
    returns[rng.random(n) < 0.1] = -200.0
    return returns


@functools.cache
def simulate_tail(rank_by: str, seed: int) -> tuple[np.ndarray, int]:
    """Baseline: the heavy lower tail; arm 1: N(100, 20), the same mean. Arms and final leader."""
    rng = np.random.default_rng(500 + seed)
    priors = []
    for returns in (tailed(rng, PRIOR_EPISODES), rng.normal(100.0, 20.0, PRIOR_EPISODES)):
        priors.append(
            ArmPrior(
                PRIOR_EPISODES,
                float(returns.mean()),
                float(returns.std(ddof=1)),
                tuple(float(r) for r in returns),
            )
        )
    bandit = ConservativeBandit(priors, 0, rank_by=rank_by, seed=seed)
    arms = np.empty(EPISODES, dtype=np.int64)
    for k in range(EPISODES):
        arm = bandit.choose()
        value = float(tailed(rng, 1)[0]) if arm == 0 else float(rng.normal(100.0, 20.0))
        bandit.report(arm, value)
        arms[k] = arm
    return arms, bandit.leader


def test_cvar10_moves_traffic_away_from_a_heavy_lower_tail() -> None:
    shares = [float(np.mean(simulate_tail("cvar10", seed)[0][-500:] == 1)) for seed in SEEDS]
    leaders = [simulate_tail("cvar10", seed)[1] for seed in SEEDS]
    print(f"cvar10: last-500 share on the light-tailed arm: min {min(shares):.3f}", sorted(shares))
    assert leaders == [1] * len(SEEDS)
    assert sum(s >= 0.8 for s in shares) >= 18, shares


def test_mean_ranking_does_not_prefer_the_light_tail() -> None:
    shares = [float(np.mean(simulate_tail("mean", seed)[0][-500:] == 1)) for seed in SEEDS]
    leaders = {simulate_tail("mean", seed)[1] for seed in SEEDS}
    print("mean: last-500 share on the light-tailed arm", sorted(shares))
    assert sum(s >= 0.8 for s in shares) < 10, shares
    assert leaders == {0, 1}


def test_cvar10_values() -> None:
    ranks = np.arange(1.0, 21.0)
    exact = ArmPrior(20, float(ranks.mean()), float(ranks.std(ddof=1)), tuple(ranks.tolist()))
    normal = ArmPrior(20, 100.0, 10.0)
    bandit = ConservativeBandit([exact, normal], 0, rank_by="cvar10", seed=0)
    arms = bandit.state()["arms"]
    assert arms[0]["cvar10"] == pytest.approx(1.5)  # worst 2 of 20
    assert abs(NORMAL_CVAR10 - 1.7550) < 1e-4
    assert arms[1]["cvar10"] == pytest.approx(100.0 - NORMAL_CVAR10 * 10.0)
    assert bandit.leader == 1
    for _ in range(10):
        bandit.restore(0, 100.0)
    for value in [-50.0] + [100.0] * 8:
        bandit.restore(1, value)
    arms = bandit.state()["arms"]
    assert arms[0]["cvar10"] == pytest.approx(2.0)  # worst 3 of 30
    # 9 served returns: the normal approximation over prior + served
    assert arms[1]["cvar10"] < 100.0 - NORMAL_CVAR10 * 10.0
    bandit.restore(1, 100.0)
    blended = (20 * (100.0 - NORMAL_CVAR10 * 10.0) + 10 * -50.0) / 30
    assert bandit.state()["arms"][1]["cvar10"] == pytest.approx(blended)


# --- standard errors, bookkeeping, state


def test_identical_returns_do_not_make_an_arm_certain() -> None:
    cartpole = [ArmPrior(20, 500.0, 0.0), ArmPrior(20, 480.0, 50.0)]
    arms = ConservativeBandit(cartpole, 0).state()["arms"]
    pooled = math.sqrt(19 * 50.0**2 / 38)
    lo, hi = arms[0]["ci95"]
    assert hi - lo == pytest.approx(2 * 1.96 * pooled / math.sqrt(20))
    arms = ConservativeBandit([ArmPrior(20, 500.0, 0.0)] * 2, 0).state()["arms"]
    lo, hi = arms[0]["ci95"]
    assert hi - lo == pytest.approx(2 * 1.96 / math.sqrt(20))  # everything 0: a std of 1
    steady = [ArmPrior(20, 500.0, 0.01), ArmPrior(20, 480.0, 50.0)]
    lo, hi = ConservativeBandit(steady, 0).state()["arms"][0]["ci95"]
    assert hi - lo == pytest.approx(2 * 1.96 * 0.1 * pooled / math.sqrt(20))  # the floor


def test_leader_ties_go_to_the_baseline() -> None:
    assert ConservativeBandit([GOOD, GOOD, GOOD], 1).leader == 1
    assert ConservativeBandit([GOOD, ArmPrior(10, 2.0, 1.0), ArmPrior(10, 2.0, 1.0)], 0).leader == 1


def test_restore_round_trips_counts_and_means() -> None:
    rng = np.random.default_rng(7)
    prior_returns = [rng.normal(mean, 30.0, 10) for mean in (50.0, 60.0, 40.0)]
    priors = [ArmPrior(10, float(r.mean()), float(r.std(ddof=1))) for r in prior_returns]
    live = ConservativeBandit(priors, 0, seed=7)
    history = []
    for _ in range(200):
        arm = live.choose()
        value = float(rng.normal((50.0, 60.0, 40.0)[arm], 30.0))
        live.report(arm, value)
        history.append((arm, value))
    restored = ConservativeBandit(priors, 0, seed=8)
    for arm, value in history:
        restored.restore(arm, value)
    state = restored.state()
    assert state == live.state()
    assert state["episodes"] == 200
    assert state["in_flight"] == 0
    for i, arm_state in enumerate(state["arms"]):
        values = [v for a, v in history if a == i]
        assert arm_state["episodes"] == len(values)
        assert arm_state["share"] == pytest.approx(len(values) / 200)
        assert arm_state["mean"] == pytest.approx(
            np.mean(np.concatenate([prior_returns[i], values]))
        )
    mu0 = state["arms"][0]["mean"]
    observed = sum(v for _, v in history)
    assert state["margin"] == pytest.approx(observed - threshold(200, mu0, ALPHA))
    assert json.loads(json.dumps(state)) == state


def test_report_and_cancel_bookkeeping() -> None:
    bandit = ConservativeBandit([GOOD, GOOD], 0, seed=0)
    state = bandit.state()
    assert [a["share"] for a in state["arms"]] == [0.0, 0.0]
    assert state["margin"] == 0.0
    arms = [bandit.choose() for _ in range(4)]

    def shares() -> list[float]:
        return [a["share"] for a in bandit.state()["arms"]]

    assert bandit.state()["in_flight"] == 4
    assert [a["in_flight"] for a in bandit.state()["arms"]] == [arms.count(0), arms.count(1)]
    assert shares() == [arms.count(0) / 4, arms.count(1) / 4]
    bandit.cancel(arms[0])
    state = bandit.state()
    assert (state["in_flight"], state["episodes"]) == (3, 0)
    rest = arms[1:]
    assert shares() == [rest.count(0) / 3, rest.count(1) / 3]
    bandit.report(arms[1], 5.0)
    state = bandit.state()
    assert (state["in_flight"], state["episodes"]) == (2, 1)
    assert state["arms"][arms[1]]["episodes"] == 1
    assert shares() == [rest.count(0) / 3, rest.count(1) / 3]  # reported still counts as served
    assert state["arms"][arms[1]]["mean"] == pytest.approx((10 * 1.0 + 5.0) / 11)
    for arm in rest[1:]:
        bandit.cancel(arm)
    assert bandit.state()["in_flight"] == 0
    with pytest.raises(ValueError, match="no episode in flight"):
        bandit.cancel(arms[1])


def test_begin_counts_an_episode_chosen_elsewhere_as_in_flight() -> None:
    bandit = ConservativeBandit([GOOD, GOOD], 0, seed=0)
    with pytest.raises(ValueError, match="arm 2 is out of range"):
        bandit.begin(2)
    bandit.begin(1)
    state = bandit.state()
    assert state["in_flight"] == 1
    assert [a["share"] for a in state["arms"]] == [0.0, 1.0]
    bandit.report(1, 3.0)
    state = bandit.state()
    assert (state["in_flight"], state["episodes"], state["arms"][1]["episodes"]) == (0, 1, 1)


def test_threads_share_one_bandit() -> None:
    bandit = ConservativeBandit([ArmPrior(20, 1.0, 1.0), ArmPrior(20, 1.2, 1.0)], 0, seed=0)

    def serve(seed: int) -> None:
        rng = np.random.default_rng(seed)
        for _ in range(250):
            arm = bandit.choose()
            bandit.report(arm, float(rng.normal(1.0 + 0.2 * arm, 1.0)))

    threads = [threading.Thread(target=serve, args=(seed,)) for seed in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    state = bandit.state()
    assert (state["episodes"], state["in_flight"]) == (1000, 0)
    assert sum(a["episodes"] for a in state["arms"]) == 1000


# --- reports from several clients (the robust view; tests/test_bandit_poisoning.py simulates it)


def without_new_keys(state: dict[str, Any]) -> dict[str, Any]:
    """``state`` less what only the robust bandit adds (its flag, its range, client counts)."""
    state = {k: v for k, v in state.items() if k not in ("robust", "clip", "clients")}
    state["arms"] = [{k: v for k, v in a.items() if k != "clients"} for a in state["arms"]]
    return state


@pytest.mark.parametrize("client", ["", "only-one"])
def test_one_client_is_the_plain_bandit(client: str) -> None:
    # a single client, lies included: nothing to tell them from the truth, the numbers stay plain
    rng = np.random.default_rng(3)
    priors = [drawn_prior(rng, mean, 100.0) for mean in BETTER]
    bandits = [ConservativeBandit(priors, 0, seed=3, robust=robust) for robust in (True, False)]
    for k in range(300):
        arms = {b.choose() for b in bandits}
        assert len(arms) == 1
        arm = arms.pop()
        value = 1e4 if k % 50 == 0 else float(rng.normal(BETTER[arm], 100.0))
        for b in bandits:
            b.report(arm, value, client)
    robust, plain = (b.state() for b in bandits)
    assert without_new_keys(robust) == without_new_keys(plain)
    assert (robust["robust"], plain["robust"], plain["clip"]) == (True, False, None)
    assert robust["clients"] == 1


def test_state_counts_clients_and_restore_takes_them() -> None:
    priors = [ArmPrior(20, 100.0, 10.0), ArmPrior(20, 90.0, 10.0)]
    rng = np.random.default_rng(5)
    history = []
    live = ConservativeBandit(priors, 0, seed=5)
    for k in range(120):
        arm = live.choose()
        client = f"10.0.0.{k % 4}" if arm == 0 else f"10.0.0.{k % 2}"
        value = float(rng.normal((100.0, 90.0)[arm], 10.0))
        live.report(arm, value, client)
        history.append((arm, value, client))
    restored = ConservativeBandit(priors, 0, seed=6)
    for arm, value, client in history:
        restored.restore(arm, value, client)
    state = restored.state()
    assert state == live.state()
    assert state["clients"] == 4
    for i, arm_state in enumerate(state["arms"]):
        assert arm_state["clients"] == len({c for a, _, c in history if a == i})
    assert json.loads(json.dumps(state)) == state
    lo, hi = state["clip"]
    # summaries: mean ± max(6 std, the largest |prior mean|)
    assert (lo, hi) == pytest.approx((90.0 - 100.0, 100.0 + 100.0))


def test_clip_range_from_the_priors() -> None:
    from seerl.arm_stats import clip_range

    known = ArmPrior(3, 10.0, 10.0, (0.0, 10.0, 20.0))
    summary = ArmPrior(5, 20.0, 30.0)
    # the known returns' extremes ± max(3 pooled, largest |mean|), a summary's mean ± 6 std
    assert clip_range([known]) == pytest.approx((0.0 - 30.0, 20.0 + 30.0))
    assert clip_range([known, summary]) == pytest.approx((20.0 - 180.0, 20.0 + 180.0))
    steady = ArmPrior(5, 20.0, 1.0)  # its std is below the pooled one: the pooled one counts
    pooled = math.sqrt((2 * 10.0**2 + 4 * 1.0**2) / 6)
    assert clip_range([known, steady]) == pytest.approx((0.0 - 20.0, 20.0 + 6 * pooled))
    assert clip_range([ArmPrior(4, -50.0, 30.0)]) == pytest.approx((-230.0, 130.0))
    assert clip_range([ArmPrior(20, 500.0, 0.0)]) == pytest.approx((0.0, 1000.0))  # CartPole
    assert clip_range([ArmPrior(3, 0.0, 0.0, (0.0, 0.0, 0.0))]) == (-1.0, 1.0)


def test_capped_weights_match_the_median_of_the_other_clients() -> None:
    from seerl.arm_stats import capped_weights as _capped_weights

    rng = np.random.default_rng(0)
    for _ in range(300):
        n = rng.integers(1, 30, size=int(rng.integers(1, 8))).astype(float)
        zeros = int(rng.integers(0, 4))
        weights = _capped_weights(n, zeros)
        for c in range(n.size):
            others = [0.0] * zeros + [float(x) for j, x in enumerate(n) if j != c]
            cap = max(1.0, float(np.median(others))) if others else math.inf
            assert weights[c] == min(n[c], cap)


def honest_and_liar(
    liar_value: float | None, rank_by: str = "mean", robust: bool = True
) -> ConservativeBandit:
    """Arm 1 (N(100, 20²), prior 20 episodes) reported by 5 honest clients (20 episodes each) and,
    unless ``liar_value`` is None, a liar reporting it 200 times; arm 0 is the baseline."""
    rng = np.random.default_rng(11)
    priors = [drawn_prior(rng, 100.0, 20.0), drawn_prior(rng, 100.0, 20.0)]
    bandit = ConservativeBandit(priors, 0, seed=11, rank_by=rank_by, robust=robust)
    for k in range(300 if liar_value is not None else 100):
        honest = k % 3 == 0 or liar_value is None
        bandit.begin(1)
        value = float(rng.normal(100.0, 20.0)) if honest else liar_value
        bandit.report(1, value, f"honest-{k % 5}" if honest else "liar")
    return bandit


@pytest.mark.parametrize("lie", [1e4, -1e4, 250.0, -50.0])
def test_a_flooding_liar_moves_a_mean_and_the_budget_little(lie: float) -> None:
    honest = honest_and_liar(None).state()
    lied = honest_and_liar(lie).state()
    se = (honest["arms"][1]["ci95"][1] - honest["arms"][1]["ci95"][0]) / (2 * 1.96)
    shift = lied["arms"][1]["mean"] - honest["arms"][1]["mean"]
    print(f"lie {lie:g}: mean moved {shift:+.2f} (honest se {se:.2f})")
    assert abs(shift) <= 1.5 * se
    # the budget: the 300 served episodes count at the robust mean, not at the liar's claims
    mu0 = lied["arms"][0]["mean"]
    observed = lied["margin"] + threshold(lied["episodes"], mu0, ALPHA)
    assert lied["episodes"] == 300
    assert abs(observed / 300 - 100.0) <= 6.0


def test_a_liar_does_not_poison_the_cvar_ranking() -> None:
    honest = honest_and_liar(None, "cvar10").state()["arms"][1]["cvar10"]
    lied = honest_and_liar(-1e4, "cvar10").state()["arms"][1]["cvar10"]
    plain = honest_and_liar(-1e4, "cvar10", robust=False).state()["arms"][1]["cvar10"]
    print(f"cvar10 of N(100, 20²): honest {honest:.1f}, with a liar {lied:.1f}, plain {plain:.0f}")
    assert abs(lied - honest) <= 10.0  # CVaR₀.₁ of N(100, 20²) is ≈ 65
    assert plain < -1000.0


def test_a_lone_client_on_an_arm_counts_as_one_episode() -> None:
    priors = [ArmPrior(20, 100.0, 10.0), ArmPrior(20, 100.0, 10.0)]
    bandit = ConservativeBandit(priors, 0, seed=0)
    for client in ("a", "b", "c"):
        bandit.restore(0, 100.0, client)
    for _ in range(50):  # only client "x" reports arm 1: the others' median n there is 0
        bandit.restore(1, 104.0, "x")  # within the pull to the prior (± 5.3)
    arm = bandit.state()["arms"][1]
    assert arm["episodes"] == 50
    assert arm["mean"] == pytest.approx((20 * 100.0 + 104.0) / 21)
