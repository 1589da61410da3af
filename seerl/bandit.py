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
  pooled over all arms, √(ΣM2 / Σ(n − 1)) (1.0 when that is 0 as well). With several reporting
  clients n, mean and M2 are the robust view below.
- **Ranking.** ``rank_by="mean"``, or ``"cvar10"``: the mean of the worst ⌈10 %⌉ of the arm's
  returns (prior returns when known, plus served). A prior known only as (n, mean, std) enters
  as the normal CVaR₀.₁ = μ − σ·φ(Φ⁻¹(0.1))/0.1 ≈ μ − 1.755σ (σ: the s of the standard
  error): on its own (over prior + served) until the arm has 10 served returns, then averaged
  with the served returns' empirical CVaR, weighted by the two counts. Its standard error is the
  mean's times :data:`CVAR_SE_SCALE`.
- **choose().** Draw θᵢ ~ N(statᵢ, seᵢ²) for every arm and take J = argmax θ. The baseline is
  played as is; another J only when the conservative check passes, else the baseline is played::

      observed + Σ_in-flight LCB(arm) + LCB(J) ≥ t·μ̂₀ − α·t·(μ̂₀ − L)

  with ``observed`` the sum of the served, reported returns of all arms (priors excluded; with
  several clients each arm's robust served mean × its served count),
  LCB(i) = meanᵢ − 1.96·seᵢ (μ̂₀ itself for an in-flight episode of the baseline), t the number
  of served episodes (reported + in flight) plus this one, and μ̂₀ the baseline's mean over
  prior + served, and L the **floor**: the return that counts as earning nothing. Wu et al.'s
  rewards lie in [0, 1]; this is their constraint on returns shifted by L,
  Σ(R − L) ≥ (1 − α)·t·(μ̂₀ − L), so α is a share of the winner's lead over the floor and the
  budget does not change when a constant is added to every return.

  - ``floor="worst"``: L is the lowest prior mean among the candidates. The budget is then α of
    the winner's measured lead over the worst candidate, in the return's own scale.
  - ``floor=None`` (the default): L = 0, the constraint as (1 − α) × the winner's cumulative return
    (α·t·|μ̂₀| when μ̂₀ < 0). Its budget vanishes when the winner's mean is near 0, whatever the
    spread of the returns (E10's LunarLander seed 31: no exploration fitted).
  - a number: L itself, e.g. a task's known worst return.

  The budget is never negative: L above μ̂₀ counts as μ̂₀.

μ₀ is not known here (Wu et al.'s unknown-baseline case): it is estimated by μ̂₀, and the check
counts the realised returns of the episodes already reported, using lower confidence bounds only
for the returns still unknown. Realised returns above μ̂₀ are budget too: even at α = 0 an arm
is explored once the baseline's served returns have beaten its estimate by enough.
``state()["margin"]`` is the left side minus the right side over the reported episodes alone:
≥ 0 means the constraint holds on what has been observed. ``leader`` is the argmax of the ranking
statistic (ties: the baseline).

**Reports from many clients** (``report(arm, value, client)``; the server passes the client's
address). One client that floods reports and lies must have bounded influence on the means, the
ranking and the budget. With ``robust=True`` (the default), once the bandit has seen more than one
client, an arm's (n, mean, M2) and served CVaR are built from per-client summaries:

1. **Per client.** Each arm keeps every reporting client's (n, mean, M2), sorted returns and
   empirical CVaR₀.₁ (from 10 returns). Client c weighs w_c = min(n_c, cap_c) episodes, with
   cap_c = max(1, the median n on this arm over the bandit's other known clients, 0 for those
   that never reported on it): a client that reports 10× as often counts like a typical one, and
   a lone client on an arm the others have not reached counts as one episode.
2. **Bounded means.** With ≥ 3 clients on the arm each client's mean is winsorised to the median
   client mean ± 2·s/√n_c, with fewer to the prior's mean ± 2·s·√(1/n_c + 1/n_prior) (s: the
   larger of the priors' pooled std, or the largest |prior mean|/3 when they have no spread,
   and the arm's robust within-client std): a lie moves a client's mean by at most 2 of that
   client's own standard errors, which shrink as it reports more. Then every client mean is clipped to a plausible range fixed from the priors,
   [min prior return − 3σ, max prior return + 3σ] for an arm whose returns are known,
   [mean − 6·max(std, σ), mean + 6·max(std, σ)] for one known only as (n, mean, std) (≈ 2σ to a
   sample extreme, 3σ beyond it, 1σ for a mean and std measured on a few episodes), the union
   over arms, σ the std pooled over the priors, each margin at least the largest |prior mean|
   (a return of 0, a total failure, always fits). A client's variance counts up to the largest a
   distribution on that range has and to 4× the median client variance (≥ 3 clients with one).
   Single returns are not clipped: an honest catastrophe the prior never saw (the cvar10 tests'
   −200 tail) keeps its weight when several clients see it.
3. **The arm.** Served: the w-weighted mean of the bounded client means, M2 = Σ (w_c/n_c)·
   (n_c − 1)·var_c + Σ w_c·(mean_c − mean)², n = Σ w_c; combined with the prior's (n, mean, M2)
   (Chan et al.). For cvar10 the clients' CVaRs with ≥ 10 returns are bounded the same way
   (radius × CVAR_SE_SCALE) and w-weighted, then averaged with the prior's CVaR (empirical when
   the prior's returns are known, else normal) by Σ w_c against the prior's count; without such
   a client the prior's CVaR moves with the arm's robust mean.
4. **Budget.** ``observed`` counts each arm as its robust served mean × its served count: a liar
   inflates the budget no more than the means.

With one client (every report from "", what the server sends when it passes no address) the
view is the plain Welford above on the returns as reported: nothing tells a lie from the truth
then, and the numbers are exactly those of the unprotected bandit. ``robust=False`` is that
unprotected bandit for every number of clients, kept as the baseline for measuring the defence
(``benchmarks/auto_poisoning.py``, ``tests/test_bandit_poisoning.py``). Not defended: many client
identities (addresses) held by one adversary, and a majority of lying clients.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from seerl.arm_stats import (
    CLIENT_VAR_RATIO,
    CLIENT_Z,
    CVAR_MIN_SERVED,
    CVAR_SE_SCALE,
    MIN_CLIENTS_TO_TRIM,
    NORMAL_CVAR10,
    Z95,
    Arm,
    ArmPrior,
    View,
    capped_weights,
    check_prior,
    clip_range,
    empirical_cvar,
    finite,
    pooled_prior_std,
    std_scale,
    winsorise,
)

RANK_BY = ("mean", "cvar10")
FLOOR_RULES = ("worst",)


def resolve_floor(floor: float | str | None, priors: Sequence[ArmPrior]) -> float | None:
    """The floor L of the budget: ``"worst"`` is the lowest prior mean, a number is itself,
    None is no floor (the budget α·t·|μ̂₀|)."""
    if floor is None:
        return None
    if isinstance(floor, str):
        if floor not in FLOOR_RULES:
            raise ValueError(f"floor must be a number, None or one of {FLOOR_RULES}, got {floor!r}")
        return min(float(p.mean) for p in priors)
    if isinstance(floor, bool) or not isinstance(floor, (int, float)) or not math.isfinite(floor):
        raise ValueError(
            f"floor must be a finite number, None or one of {FLOOR_RULES}, got {floor!r}"
        )
    return float(floor)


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


class ConservativeBandit:
    """Assigns each new episode an arm; see the module docstring for the algorithm.

    Thread-safe: every public method holds the instance's lock. ``robust=False`` turns off the
    defence against a flooding, lying client (per-client weights, bounded client means): the
    unprotected bandit, every report counted as is, kept to measure what the defence holds.
    """

    def __init__(
        self,
        priors: Sequence[ArmPrior],
        baseline: int,
        *,
        alpha: float = 0.05,
        rank_by: str = "mean",
        seed: int | None = None,
        robust: bool = True,
        floor: float | str | None = None,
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
            check_prior(i, prior)
        self.alpha = float(alpha)
        self.floor_rule = floor
        self.floor = resolve_floor(floor, priors)
        self.rank_by = rank_by
        self.baseline = baseline
        self.robust = bool(robust)
        self.clip = clip_range(priors) if self.robust else None
        pooled = pooled_prior_std(priors)
        # the noise a client's mean is judged against; a prior without spread says nothing of it
        self._noise = pooled if pooled > 0.0 else max(abs(float(p.mean)) for p in priors) / 3.0
        if not self._noise > 0.0:
            self._noise = 1.0
        self._arms = [Arm(prior) for prior in priors]
        self._clients: set[str] = set()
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

    def report(self, arm: int, value: float, client: str = "") -> None:
        """An in-flight episode of ``arm`` ended with return ``value``, reported by ``client``
        (the server passes the client's address)."""
        with self._lock:
            self._check_in_flight(arm, "report")
            value = finite(value)
            self._arms[arm].in_flight -= 1
            self._add(arm, value, client)

    def cancel(self, arm: int) -> None:
        """An in-flight episode of ``arm`` will never report (it expired)."""
        with self._lock:
            self._check_in_flight(arm, "cancel")
            self._arms[arm].in_flight -= 1

    def restore(self, arm: int, value: float, client: str = "") -> None:
        """Replay a persisted, already reported episode of ``arm`` (at start-up), reported by
        ``client``: served, never in flight."""
        with self._lock:
            self._check_arm(arm)
            self._add(arm, finite(value), client)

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
            observed = self._observed()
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
                        "clients": len(arm.clients),
                    }
                )
            return {
                "alpha": self.alpha,
                "floor": self.floor,
                "floor_rule": self.floor_rule if isinstance(self.floor_rule, str) else None,
                "rank_by": self.rank_by,
                "baseline": self.baseline,
                "leader": leader,
                "episodes": reported,
                "in_flight": in_flight,
                "margin": observed - self._threshold(reported, mu0),
                "arms": arms,
                "clients": len(self._clients),
                "robust": self.robust,
                "clip": None if self.clip is None else list(self.clip),
            }

    def _add(self, arm: int, value: float, client: str) -> None:
        client = str(client)
        if client not in self._clients:
            self._clients.add(client)
            for a in self._arms:  # a new client changes every arm's caps
                a.view = None
        self._arms[arm].add(value, client)

    def _threshold(self, t: int, mu0: float) -> float:
        lead = abs(mu0) if self.floor is None else max(mu0 - self.floor, 0.0)
        return t * mu0 - self.alpha * t * lead

    def _observed(self) -> float:
        return math.fsum(self._view(a).observed for a in self._arms)

    def _affordable(self, arm: int, estimates: Sequence[_Estimate]) -> bool:
        """The conservative check for playing ``arm`` (not the baseline) next."""
        mu0 = estimates[self.baseline].mean
        observed = self._observed()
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
        views = [self._view(a) for a in self._arms]
        dof = math.fsum(v.count - 1 for v in views)
        pooled = math.sqrt(math.fsum(v.m2 for v in views) / dof) if dof > 0 else 0.0
        if not pooled > 0.0:
            pooled = 1.0
        estimates = []
        for arm, view in zip(self._arms, views, strict=True):
            scale = std_scale(view.count, view.std, pooled)
            se = scale / math.sqrt(view.count)
            cvar = self._cvar10(arm, view, scale, pooled)
            if self.rank_by == "cvar10":
                stat, stat_se = cvar, CVAR_SE_SCALE * se
            else:
                stat, stat_se = view.mean, se
            estimates.append(_Estimate(view.mean, se, stat, stat_se, cvar))
        return estimates

    def _view(self, arm: Arm) -> View:
        if arm.view is None:
            arm.view = self._robust_view(arm) if self.robust else arm.plain_view()
        return arm.view

    def _robust_view(self, arm: Arm) -> View:
        """The arm's view over its clients (see the module docstring)."""
        if len(arm.clients) == 0 or len(self._clients) == 1 or self.clip is None:
            return arm.plain_view()  # one client: nothing to tell a lie from the truth by
        lo, hi = self.clip
        prior = arm.prior
        n = arm.clients.n
        k = n.size
        weights = capped_weights(n, len(self._clients) - k)

        # a client's variance: at most the largest a distribution on [lo, hi] has, and 4x the
        # median client's
        several = n > 1
        variances = np.zeros(k)
        variances[several] = arm.clients.m2[several] / (n[several] - 1.0)
        variances = np.minimum(variances, (hi - lo) ** 2 / 4.0)
        if np.count_nonzero(several) >= MIN_CLIENTS_TO_TRIM:
            variances = np.minimum(variances, CLIENT_VAR_RATIO * np.median(variances[several]))
        parts = weights / n * (n - 1.0)
        within = float(np.sum(parts * variances))
        dof = float(np.sum(parts))
        noise = max(self._noise, math.sqrt(within / dof)) if dof > 0 else self._noise

        radii = CLIENT_Z * noise / np.sqrt(n)
        means = arm.clients.mean
        if k < MIN_CLIENTS_TO_TRIM:  # too few for a median: judged by the prior
            reach = CLIENT_Z * noise * np.sqrt(1.0 / n + 1.0 / prior.episodes)
            means = np.clip(means, prior.mean - reach, prior.mean + reach)
        means = winsorise(means, radii, lo, hi)
        total = float(np.sum(weights))
        served_mean = float(np.sum(weights * means)) / total
        served_m2 = within + float(np.sum(weights * (means - served_mean) ** 2))

        cvars = arm.clients.cvar
        tail = ~np.isnan(cvars)
        cvar_weight = float(np.sum(weights[tail]))
        served_cvar = 0.0
        if cvar_weight > 0.0:
            cvars = winsorise(cvars[tail], CVAR_SE_SCALE * radii[tail], lo, hi)
            served_cvar = float(np.sum(weights[tail] * cvars)) / cvar_weight

        n0, mean0 = float(prior.episodes), float(prior.mean)
        m2_0 = float(prior.std) ** 2 * (prior.episodes - 1)
        count = n0 + total
        delta = served_mean - mean0
        return View(
            count=count,
            mean=mean0 + delta * total / count,
            m2=m2_0 + served_m2 + delta * delta * n0 * total / count,
            observed=served_mean * len(arm.served),
            plain=False,
            cvar_weight=cvar_weight,
            served_cvar=served_cvar,
        )

    @staticmethod
    def _cvar10(arm: Arm, view: View, scale: float, pooled: float) -> float:
        prior = arm.prior
        if view.plain:
            if arm.all_sorted is not None:
                return empirical_cvar(arm.all_sorted)
            if len(arm.served) < CVAR_MIN_SERVED:
                return arm.mean - NORMAL_CVAR10 * scale
            prior_cvar = prior.mean - NORMAL_CVAR10 * std_scale(prior.episodes, prior.std, pooled)
            served_cvar = empirical_cvar(arm.served_sorted)
            weight = prior.episodes / arm.count
            return weight * prior_cvar + (1.0 - weight) * served_cvar
        if arm.prior_cvar is not None:
            if view.cvar_weight == 0.0:  # no client has enough returns: the prior's tail, moved
                return arm.prior_cvar + view.mean - prior.mean
            prior_cvar = arm.prior_cvar
        else:
            if view.cvar_weight == 0.0:
                return view.mean - NORMAL_CVAR10 * scale
            prior_cvar = prior.mean - NORMAL_CVAR10 * std_scale(prior.episodes, prior.std, pooled)
        weight = prior.episodes / (prior.episodes + view.cvar_weight)
        return weight * prior_cvar + (1.0 - weight) * view.served_cvar

    def _check_arm(self, arm: int) -> None:
        if not 0 <= arm < len(self._arms):
            raise ValueError(f"arm {arm} is out of range for {len(self._arms)} arms")

    def _check_in_flight(self, arm: int, what: str) -> None:
        self._check_arm(arm)
        if self._arms[arm].in_flight == 0:
            raise ValueError(f"cannot {what} arm {arm}: it has no episode in flight")
