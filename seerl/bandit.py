"""Which candidate serves a new episode in ``auto`` mode: a conservative bandit (Wu, Shariff,
Lattimore and Szepesvári 2016, "Conservative Bandits", ICML).

Each arm is a candidate of the decision table; the baseline arm is the decision's winner. An
episode gets one arm for its whole length, and its return is reported when it ends. Over all
episodes served the cumulative return is kept at or above (1 − α) times what always serving the
baseline would have earned; inside that budget the bandit explores by Thompson sampling, so
traffic moves to a better candidate when there is one.

- **Statistics.** An arm starts from its :class:`ArmPrior` (the decision's D (+ F) episodes) as
  (n, mean, M2) and adds each served, reported return (Welford). Its standard error is s/√n with
  s its own std (floored at 0.1 × the pooled std) when n ≥ 5 and that std is > 0, else the std
  pooled over all arms, √(ΣM2 / Σ(n − 1)) (1.0 when that is 0 as well).
- **Ranking.** ``rank_by="mean"``, or ``"cvar10"``: the mean of the worst ⌈10 %⌉ of the arm's
  returns (prior returns when known, plus served). A prior known only as (n, mean, std) enters
  as the normal CVaR₀.₁ = μ − σ·φ(Φ⁻¹(0.1))/0.1 ≈ μ − 1.755σ (σ: the s of the standard
  error): on its own (over prior + served) until the arm has 10 served returns, then averaged
  with the served returns' empirical CVaR, weighted by the two counts. Its standard error is the
  mean's times :data:`CVAR_SE_SCALE`.
- **choose().** Draw θᵢ ~ N(statᵢ, seᵢ²) for every arm and take J = argmax θ. The baseline is
  played as is; another J only when the conservative check passes, else the baseline is played::

      observed + Σ_in-flight LCB(arm) + LCB(J) ≥ t·μ̂₀ − α·t·|μ̂₀|

  with ``observed`` the sum of the served, reported returns of all arms (priors excluded),
  LCB(i) = meanᵢ − 1.96·seᵢ (μ̂₀ itself for an in-flight episode of the baseline), t the number
  of served episodes (reported + in flight) plus this one, and μ̂₀ the baseline's mean over
  prior + served. The right side is (1 − α)·t·μ̂₀ when μ̂₀ ≥ 0; the |μ̂₀| keeps α a loss allowance
  when returns are negative.

μ₀ is not known here (Wu et al.'s unknown-baseline case): it is estimated by μ̂₀, and the check
counts the realised returns of the episodes already reported, using lower confidence bounds only
for the returns still unknown. Realised returns above μ̂₀ are budget too: even at α = 0 an arm
is explored once the baseline's served returns have beaten its estimate by enough.
``state()["margin"]`` is the left side minus the right side over the reported episodes alone:
≥ 0 means the constraint holds on what has been observed. ``leader`` is the argmax of the ranking
statistic (ties: the baseline).
"""

from __future__ import annotations

import bisect
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any

import numpy as np

RANK_BY = ("mean", "cvar10")
CVAR_LEVEL = 0.1
# CVaR₀.₁ of N(μ, σ²) is μ − NORMAL_CVAR10·σ (≈ 1.755)
NORMAL_CVAR10 = NormalDist().pdf(NormalDist().inv_cdf(CVAR_LEVEL)) / CVAR_LEVEL
# The empirical CVaR₀.₁ of n normal returns has an asymptotic sd of ≈ 1.93·σ/√n (its influence
# function is min(x − VaR, 0)/0.1 + VaR); 2 rounds it up.
CVAR_SE_SCALE = 2.0
Z95 = 1.96
MIN_OWN_STD_EPISODES = 5  # below this many episodes an arm's own std is too noisy to use
# An arm's own std of 0 (a prior of identical returns, CartPole's 500.0 ± 0) says nothing of the
# next episode and reads as the pooled std. A std just above 0 (one odd return among identical
# ones) would still make the arm look certain for ever, so an own std is floored at this fraction
# of the pooled std: an arm that really is steadier than the others keeps most of that benefit.
STD_FLOOR = 0.1
CVAR_MIN_SERVED = 10  # served returns an arm needs before their empirical CVaR counts


@dataclass(frozen=True)
class ArmPrior:
    """What the decision measured of one candidate before serving: its D (+ F) episodes."""

    episodes: int
    mean: float
    std: float  # sample std (ddof = 1), 0 for one episode
    returns: tuple[float, ...] | None = None  # per-episode returns when known (an exact cvar10)


@dataclass(frozen=True)
class _Estimate:
    """An arm's numbers as of now: over prior + served episodes."""

    mean: float
    se: float
    stat: float  # the ranking statistic
    stat_se: float
    cvar10: float

    @property
    def lcb(self) -> float:
        return self.mean - Z95 * self.se


class _Arm:
    """Mutable per-arm bookkeeping; read and written under the bandit's lock."""

    def __init__(self, prior: ArmPrior) -> None:
        self.prior = prior
        self.count = prior.episodes
        self.mean = float(prior.mean)
        self.m2 = float(prior.std) ** 2 * (prior.episodes - 1)
        self.served: list[float] = []  # reported returns, in order
        self.served_sorted: list[float] = []
        self.served_total = 0.0
        # prior + served returns, sorted; None when the prior's returns are not known
        self.all_sorted = None if prior.returns is None else sorted(map(float, prior.returns))
        self.in_flight = 0

    @property
    def std(self) -> float:
        return math.sqrt(self.m2 / (self.count - 1)) if self.count > 1 else 0.0

    def add(self, value: float) -> None:
        self.served.append(value)
        bisect.insort(self.served_sorted, value)
        self.served_total += value
        self.count += 1
        delta = value - self.mean
        self.mean += delta / self.count
        self.m2 += delta * (value - self.mean)
        if self.all_sorted is not None:
            bisect.insort(self.all_sorted, value)


def _scale(episodes: int, std: float, pooled: float) -> float:
    """The std an arm's standard error and normal CVaR use (see the module docstring)."""
    if episodes >= MIN_OWN_STD_EPISODES and std > 0.0:
        return max(std, STD_FLOOR * pooled)
    return pooled


def _empirical_cvar(ordered: Sequence[float]) -> float:
    """Mean of the worst ⌈10 %⌉ of ``ordered`` (sorted ascending)."""
    k = -(-len(ordered) // 10)
    return math.fsum(ordered[:k]) / k


class ConservativeBandit:
    """Assigns each new episode an arm; see the module docstring for the algorithm.

    Thread-safe: every public method holds the instance's lock.
    """

    def __init__(
        self,
        priors: Sequence[ArmPrior],
        baseline: int,
        *,
        alpha: float = 0.05,
        rank_by: str = "mean",
        seed: int | None = None,
    ) -> None:
        if len(priors) == 0:
            raise ValueError("a conservative bandit needs at least one arm, got none")
        if not isinstance(baseline, int) or not 0 <= baseline < len(priors):
            raise ValueError(f"baseline {baseline} is out of range for {len(priors)} arms")
        if not 0.0 <= alpha < 1.0:
            raise ValueError(f"alpha must be in [0, 1), got {alpha}")
        if rank_by not in RANK_BY:
            raise ValueError(f"rank_by must be one of {RANK_BY}, got {rank_by!r}")
        for i, prior in enumerate(priors):
            _check_prior(i, prior)
        self.alpha = float(alpha)
        self.rank_by = rank_by
        self.baseline = baseline
        self._arms = [_Arm(prior) for prior in priors]
        self._rng = np.random.default_rng(seed)
        self._lock = threading.Lock()

    def choose(self) -> int:
        """The arm of a new episode, counted as in flight until it is reported or cancelled."""
        with self._lock:
            estimates = self._estimates()
            draws = self._rng.normal([e.stat for e in estimates], [e.stat_se for e in estimates])
            arm = int(np.argmax(draws))
            if arm != self.baseline and not self._affordable(arm, estimates):
                arm = self.baseline
            self._arms[arm].in_flight += 1
            return arm

    def begin(self, arm: int) -> None:
        """Count an episode of ``arm`` as in flight that this instance did not choose (another
        process of the server assigned it)."""
        with self._lock:
            self._check_arm(arm)
            self._arms[arm].in_flight += 1

    def report(self, arm: int, value: float) -> None:
        """An in-flight episode of ``arm`` ended with return ``value``."""
        with self._lock:
            self._check_in_flight(arm, "report")
            value = _finite(value)
            self._arms[arm].in_flight -= 1
            self._arms[arm].add(value)

    def cancel(self, arm: int) -> None:
        """An in-flight episode of ``arm`` will never report (it expired)."""
        with self._lock:
            self._check_in_flight(arm, "cancel")
            self._arms[arm].in_flight -= 1

    def restore(self, arm: int, value: float) -> None:
        """Replay a persisted, already reported episode of ``arm`` (at start-up): served, never
        in flight."""
        with self._lock:
            self._check_arm(arm)
            self._arms[arm].add(_finite(value))

    @property
    def leader(self) -> int:
        """The arm the ranking statistic puts first over prior + served (ties: the baseline,
        then the lowest index)."""
        with self._lock:
            return self._leader(self._estimates())

    def state(self) -> dict[str, Any]:
        """A JSON-able summary: the arms' numbers, traffic shares and the constraint's margin."""
        with self._lock:
            estimates = self._estimates()
            leader = self._leader(estimates)
            reported = sum(len(a.served) for a in self._arms)
            in_flight = sum(a.in_flight for a in self._arms)
            mu0 = estimates[self.baseline].mean
            observed = math.fsum(a.served_total for a in self._arms)
            arms = []
            for i, (arm, e) in enumerate(zip(self._arms, estimates, strict=True)):
                taken = len(arm.served) + arm.in_flight
                arms.append(
                    {
                        "index": i,
                        "prior_episodes": arm.prior.episodes,
                        "episodes": len(arm.served),
                        "in_flight": arm.in_flight,
                        "mean": e.mean,
                        "ci95": [e.lcb, e.mean + Z95 * e.se],
                        "cvar10": e.cvar10,
                        "share": taken / (reported + in_flight) if reported + in_flight else 0.0,
                        "leader": i == leader,
                        "baseline": i == self.baseline,
                    }
                )
            return {
                "alpha": self.alpha,
                "rank_by": self.rank_by,
                "baseline": self.baseline,
                "leader": leader,
                "episodes": reported,
                "in_flight": in_flight,
                "margin": observed - self._threshold(reported, mu0),
                "arms": arms,
            }

    def _threshold(self, t: int, mu0: float) -> float:
        return t * mu0 - self.alpha * t * abs(mu0)

    def _affordable(self, arm: int, estimates: Sequence[_Estimate]) -> bool:
        """The conservative check for playing ``arm`` (not the baseline) next."""
        mu0 = estimates[self.baseline].mean
        observed = math.fsum(a.served_total for a in self._arms)
        pending = math.fsum(
            a.in_flight * (mu0 if i == self.baseline else estimates[i].lcb)
            for i, a in enumerate(self._arms)
        )
        t = sum(len(a.served) + a.in_flight for a in self._arms) + 1
        return observed + pending + estimates[arm].lcb >= self._threshold(t, mu0)

    def _leader(self, estimates: Sequence[_Estimate]) -> int:
        best = max(e.stat for e in estimates)
        if estimates[self.baseline].stat == best:
            return self.baseline
        return next(i for i, e in enumerate(estimates) if e.stat == best)

    def _estimates(self) -> list[_Estimate]:
        dof = sum(a.count - 1 for a in self._arms)
        pooled = math.sqrt(math.fsum(a.m2 for a in self._arms) / dof) if dof > 0 else 0.0
        if not pooled > 0.0:
            pooled = 1.0
        estimates = []
        for arm in self._arms:
            scale = _scale(arm.count, arm.std, pooled)
            se = scale / math.sqrt(arm.count)
            cvar = self._cvar10(arm, scale, pooled)
            if self.rank_by == "cvar10":
                stat, stat_se = cvar, CVAR_SE_SCALE * se
            else:
                stat, stat_se = arm.mean, se
            estimates.append(_Estimate(arm.mean, se, stat, stat_se, cvar))
        return estimates

    @staticmethod
    def _cvar10(arm: _Arm, scale: float, pooled: float) -> float:
        if arm.all_sorted is not None:
            return _empirical_cvar(arm.all_sorted)
        if len(arm.served) < CVAR_MIN_SERVED:
            return arm.mean - NORMAL_CVAR10 * scale
        prior = arm.prior
        prior_cvar = prior.mean - NORMAL_CVAR10 * _scale(prior.episodes, prior.std, pooled)
        served_cvar = _empirical_cvar(arm.served_sorted)
        weight = prior.episodes / arm.count
        return weight * prior_cvar + (1.0 - weight) * served_cvar

    def _check_arm(self, arm: int) -> None:
        if not 0 <= arm < len(self._arms):
            raise ValueError(f"arm {arm} is out of range for {len(self._arms)} arms")

    def _check_in_flight(self, arm: int, what: str) -> None:
        self._check_arm(arm)
        if self._arms[arm].in_flight == 0:
            raise ValueError(f"cannot {what} arm {arm}: it has no episode in flight")


def _check_prior(index: int, prior: ArmPrior) -> None:
    if prior.episodes < 1:
        raise ValueError(f"arm {index}: a prior needs at least 1 episode, got {prior.episodes}")
    if not (math.isfinite(prior.mean) and math.isfinite(prior.std)):
        raise ValueError(
            f"arm {index}: the prior's mean and std must be finite, got {prior.mean}, {prior.std}"
        )
    if prior.std < 0:
        raise ValueError(f"arm {index}: the prior's std must be >= 0, got {prior.std}")
    if prior.returns is not None:
        if len(prior.returns) != prior.episodes:
            raise ValueError(
                f"arm {index}: the prior has {len(prior.returns)} returns for "
                f"{prior.episodes} episodes"
            )
        if not all(math.isfinite(r) for r in prior.returns):
            raise ValueError(f"arm {index}: the prior's returns must all be finite")


def _finite(value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"a return must be finite, got {value}")
    return value
