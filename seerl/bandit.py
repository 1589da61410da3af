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

      observed + Σ_in-flight LCB(arm) + LCB(J) ≥ t·μ̂₀ − α·t·|μ̂₀|

  with ``observed`` the sum of the served, reported returns of all arms (priors excluded; with
  several clients each arm's robust served mean × its served count),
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
# Reports from several clients (see the module docstring)
CLIP_STD_RETURNS = 3.0  # beyond the prior's extreme returns, in pooled stds
CLIP_STD_SUMMARY = 6.0  # around a prior known only as (n, mean, std), in stds
CLIENT_Z = 2.0  # a client's mean may sit this many of its own standard errors off the median
CLIENT_VAR_RATIO = 4.0  # a client's variance counts up to this multiple of the median one
MIN_CLIENTS_TO_TRIM = 3  # clients an arm needs before a median says which one is off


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


@dataclass(frozen=True)
class _View:
    """An arm's (n, mean, M2) over prior + served as the estimates use them, and its part of the
    check's ``observed``; ``plain`` when it is the arm's own Welford over every served return."""

    count: float
    mean: float
    m2: float
    observed: float
    plain: bool = True
    cvar_weight: float = 0.0  # Σ w_c over the clients whose CVaR counts (robust view only)
    served_cvar: float = 0.0

    @property
    def std(self) -> float:
        return math.sqrt(self.m2 / (self.count - 1)) if self.count > 1 else 0.0


class _Clients:
    """The served returns of each client on one arm: n, mean, M2 (Welford), the returns sorted
    and their empirical CVaR₀.₁ (NaN below CVAR_MIN_SERVED returns); row i is client i, in
    arrays that grow by doubling (``n`` etc. are the filled rows)."""

    def __init__(self) -> None:
        self.index: dict[str, int] = {}
        self.ordered: list[list[float]] = []
        self._rows = np.zeros((4, 0))  # n, mean, m2, cvar by client
        self._stale: set[int] = set()  # rows whose cvar is out of date

    def __len__(self) -> int:
        return len(self.ordered)

    @property
    def n(self) -> np.ndarray:
        return self._rows[0, : len(self)]

    @property
    def mean(self) -> np.ndarray:
        return self._rows[1, : len(self)]

    @property
    def m2(self) -> np.ndarray:
        return self._rows[2, : len(self)]

    @property
    def cvar(self) -> np.ndarray:
        for i in self._stale:  # computed when asked: most arms never need them
            self._rows[3, i] = _empirical_cvar(self.ordered[i])
        self._stale.clear()
        return self._rows[3, : len(self)]

    def add(self, client: str, value: float) -> None:
        i = self.index.setdefault(client, len(self))
        if i == len(self):
            if i == self._rows.shape[1]:
                grown = np.zeros((4, max(8, 2 * i)))
                grown[:, :i] = self._rows
                grown[3, i:] = math.nan
                self._rows = grown
            self.ordered.append([])
        rows = self._rows
        n = rows[0, i] + 1.0
        mean = float(rows[1, i])
        delta = value - mean
        mean += delta / n
        rows[0, i], rows[1, i] = n, mean
        rows[2, i] += delta * (value - mean)
        bisect.insort(self.ordered[i], value)
        if n >= CVAR_MIN_SERVED:
            self._stale.add(i)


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
        self.prior_cvar = (
            None if prior.returns is None else _empirical_cvar(sorted(map(float, prior.returns)))
        )
        self.in_flight = 0
        self.clients = _Clients()
        self.view: _View | None = None  # cached; None after a change

    @property
    def std(self) -> float:
        return math.sqrt(self.m2 / (self.count - 1)) if self.count > 1 else 0.0

    def add(self, value: float, client: str) -> None:
        self.served.append(value)
        bisect.insort(self.served_sorted, value)
        self.served_total += value
        self.count += 1
        delta = value - self.mean
        self.mean += delta / self.count
        self.m2 += delta * (value - self.mean)
        if self.all_sorted is not None:
            bisect.insort(self.all_sorted, value)
        self.clients.add(client, value)
        self.view = None

    def plain_view(self) -> _View:
        return _View(self.count, self.mean, self.m2, self.served_total)


def _scale(episodes: float, std: float, pooled: float) -> float:
    """The std an arm's standard error and normal CVaR use (see the module docstring)."""
    if episodes >= MIN_OWN_STD_EPISODES and std > 0.0:
        return max(std, STD_FLOOR * pooled)
    return pooled


def _empirical_cvar(ordered: Sequence[float]) -> float:
    """Mean of the worst ⌈10 %⌉ of ``ordered`` (sorted ascending)."""
    k = -(-len(ordered) // 10)
    return math.fsum(ordered[:k]) / k


def _pooled_prior_std(priors: Sequence[ArmPrior]) -> float:
    dof = sum(p.episodes - 1 for p in priors)
    m2 = math.fsum(float(p.std) ** 2 * (p.episodes - 1) for p in priors)
    return math.sqrt(m2 / dof) if dof > 0 else 0.0


def clip_range(priors: Sequence[ArmPrior]) -> tuple[float, float]:
    """The plausible range of a return given the priors, [lo, hi]: robust mode clips client means
    and CVaRs to it (see the module docstring)."""
    pooled = _pooled_prior_std(priors)
    floor = max(abs(float(p.mean)) for p in priors)
    lo, hi = math.inf, -math.inf
    for p in priors:
        if p.returns is not None:
            margin = max(CLIP_STD_RETURNS * pooled, floor)
            lo, hi = min(lo, min(p.returns) - margin), max(hi, max(p.returns) + margin)
        else:
            margin = max(CLIP_STD_SUMMARY * max(float(p.std), pooled), floor)
            lo, hi = min(lo, p.mean - margin), max(hi, p.mean + margin)
    if not hi > lo:  # every prior return 0
        lo, hi = lo - 1.0, hi + 1.0
    return float(lo), float(hi)


def _capped_weights(n: np.ndarray, zeros: int) -> np.ndarray:
    """min(n_c, max(1, median of the others' n)) for each client c of an arm, the others being
    its other clients and ``zeros`` clients with 0 returns on it; n_c when there are no others."""
    k = n.size
    size = zeros + k - 1  # the others of each client
    if size == 0:
        return n.copy()
    order = np.argsort(n, kind="stable")
    ordered = n[order]
    skip = zeros + np.arange(k)  # where each client sits among zeros + ordered

    def at(i: int) -> np.ndarray:
        """Element i of zeros + ordered without the client's own entry, for every client."""
        j = np.where(i < skip, i, i + 1) - zeros
        return np.where(j < 0, 0.0, ordered[np.clip(j, 0, k - 1)])

    half = size // 2
    others = at(half) if size % 2 else (at(half - 1) + at(half)) / 2.0
    weights = np.empty(k)
    weights[order] = np.minimum(ordered, np.maximum(1.0, others))
    return weights


def _winsorise(values: np.ndarray, radii: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Each value pulled to within its radius of the values' median (when there are ≥ 3), then
    into [lo, hi]."""
    if values.size >= MIN_CLIENTS_TO_TRIM:
        centre = float(np.median(values))
        values = np.clip(values, centre - radii, centre + radii)
    return np.clip(values, lo, hi)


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
        self.robust = bool(robust)
        self.clip = clip_range(priors) if self.robust else None
        pooled = _pooled_prior_std(priors)
        # the noise a client's mean is judged against; a prior without spread says nothing of it
        self._noise = pooled if pooled > 0.0 else max(abs(float(p.mean)) for p in priors) / 3.0
        if not self._noise > 0.0:
            self._noise = 1.0
        self._arms = [_Arm(prior) for prior in priors]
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
            value = _finite(value)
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
            self._add(arm, _finite(value), client)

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
        return t * mu0 - self.alpha * t * abs(mu0)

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
            scale = _scale(view.count, view.std, pooled)
            se = scale / math.sqrt(view.count)
            cvar = self._cvar10(arm, view, scale, pooled)
            if self.rank_by == "cvar10":
                stat, stat_se = cvar, CVAR_SE_SCALE * se
            else:
                stat, stat_se = view.mean, se
            estimates.append(_Estimate(view.mean, se, stat, stat_se, cvar))
        return estimates

    def _view(self, arm: _Arm) -> _View:
        if arm.view is None:
            arm.view = self._robust_view(arm) if self.robust else arm.plain_view()
        return arm.view

    def _robust_view(self, arm: _Arm) -> _View:
        """The arm's view over its clients (see the module docstring)."""
        if len(arm.clients) == 0 or len(self._clients) == 1 or self.clip is None:
            return arm.plain_view()  # one client: nothing to tell a lie from the truth by
        lo, hi = self.clip
        prior = arm.prior
        n = arm.clients.n
        k = n.size
        weights = _capped_weights(n, len(self._clients) - k)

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
        means = _winsorise(means, radii, lo, hi)
        total = float(np.sum(weights))
        served_mean = float(np.sum(weights * means)) / total
        served_m2 = within + float(np.sum(weights * (means - served_mean) ** 2))

        cvars = arm.clients.cvar
        tail = ~np.isnan(cvars)
        cvar_weight = float(np.sum(weights[tail]))
        served_cvar = 0.0
        if cvar_weight > 0.0:
            cvars = _winsorise(cvars[tail], CVAR_SE_SCALE * radii[tail], lo, hi)
            served_cvar = float(np.sum(weights[tail] * cvars)) / cvar_weight

        n0, mean0 = float(prior.episodes), float(prior.mean)
        m2_0 = float(prior.std) ** 2 * (prior.episodes - 1)
        count = n0 + total
        delta = served_mean - mean0
        return _View(
            count=count,
            mean=mean0 + delta * total / count,
            m2=m2_0 + served_m2 + delta * delta * n0 * total / count,
            observed=served_mean * len(arm.served),
            plain=False,
            cvar_weight=cvar_weight,
            served_cvar=served_cvar,
        )

    @staticmethod
    def _cvar10(arm: _Arm, view: _View, scale: float, pooled: float) -> float:
        prior = arm.prior
        if view.plain:
            if arm.all_sorted is not None:
                return _empirical_cvar(arm.all_sorted)
            if len(arm.served) < CVAR_MIN_SERVED:
                return arm.mean - NORMAL_CVAR10 * scale
            prior_cvar = prior.mean - NORMAL_CVAR10 * _scale(prior.episodes, prior.std, pooled)
            served_cvar = _empirical_cvar(arm.served_sorted)
            weight = prior.episodes / arm.count
            return weight * prior_cvar + (1.0 - weight) * served_cvar
        if arm.prior_cvar is not None:
            if view.cvar_weight == 0.0:  # no client has enough returns: the prior's tail, moved
                return arm.prior_cvar + view.mean - prior.mean
            prior_cvar = arm.prior_cvar
        else:
            if view.cvar_weight == 0.0:
                return view.mean - NORMAL_CVAR10 * scale
            prior_cvar = prior.mean - NORMAL_CVAR10 * _scale(prior.episodes, prior.std, pooled)
        weight = prior.episodes / (prior.episodes + view.cvar_weight)
        return weight * prior_cvar + (1.0 - weight) * view.served_cvar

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
