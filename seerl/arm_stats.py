"""One candidate's evidence for :mod:`seerl.bandit`: its prior, the served returns of each client
that reported on it, and the statistics the bandit reads off them.

An arm starts from its :class:`ArmPrior` (the decision's D (+ F) episodes) as (n, mean, M2) and
adds each served, reported return (Welford), per client (:class:`Clients`). With several clients
the bandit reads a robust view (``seerl.bandit.ConservativeBandit._robust_view``): each client
counts as at most :func:`capped_weights` episodes and its mean is pulled toward the median
client's (:func:`winsorise`), inside the range the priors set (:func:`clip_range`). The
constants below say how far; the module docstring of :mod:`seerl.bandit` gives the why.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any

import numpy as np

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
class View:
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


class Clients:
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
            self._rows[3, i] = empirical_cvar(self.ordered[i])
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


class Arm:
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
            None if prior.returns is None else empirical_cvar(sorted(map(float, prior.returns)))
        )
        self.in_flight = 0
        self.clients = Clients()
        self.view: View | None = None  # cached; None after a change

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

    def plain_view(self) -> View:
        return View(self.count, self.mean, self.m2, self.served_total)


def std_scale(episodes: float, std: float, pooled: float) -> float:
    """The std an arm's standard error and normal CVaR use (see the module docstring)."""
    if episodes >= MIN_OWN_STD_EPISODES and std > 0.0:
        return max(std, STD_FLOOR * pooled)
    return pooled


def empirical_cvar(ordered: Sequence[float]) -> float:
    """Mean of the worst ⌈10 %⌉ of ``ordered`` (sorted ascending)."""
    k = -(-len(ordered) // 10)
    return math.fsum(ordered[:k]) / k


def pooled_prior_std(priors: Sequence[ArmPrior]) -> float:
    dof = sum(p.episodes - 1 for p in priors)
    m2 = math.fsum(float(p.std) ** 2 * (p.episodes - 1) for p in priors)
    return math.sqrt(m2 / dof) if dof > 0 else 0.0


def clip_range(priors: Sequence[ArmPrior]) -> tuple[float, float]:
    """The plausible range of a return given the priors, [lo, hi]: robust mode clips client means
    and CVaRs to it (see the module docstring)."""
    pooled = pooled_prior_std(priors)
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


def capped_weights(n: np.ndarray, zeros: int) -> np.ndarray:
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


def winsorise(values: np.ndarray, radii: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Each value pulled to within its radius of the values' median (when there are ≥ 3), then
    into [lo, hi]."""
    if values.size >= MIN_CLIENTS_TO_TRIM:
        centre = float(np.median(values))
        values = np.clip(values, centre - radii, centre + radii)
    return np.clip(values, lo, hi)


def check_prior(index: int, prior: ArmPrior) -> None:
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


def finite(value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"a return must be finite, got {value}")
    return value


def decision_priors(decision: dict[str, Any]) -> list[tuple[dict[str, Any], ArmPrior]]:
    """Each row of a decision table (``selection.json``'s ``decision``) with its prior: the
    decision's episodes of that candidate plus its confirmation's (the F fresh ones)."""
    confirmations = {r["name"]: r for r in decision.get("confirmation") or []}
    out = []
    for row in decision["candidates"]:
        returns = [float(r) for r in row.get("returns") or []]
        confirmation = confirmations.get(row["name"])
        if confirmation is not None:
            returns += [float(r) for r in confirmation.get("returns") or []]
        if returns:
            prior = ArmPrior(
                len(returns), float(np.mean(returns)), float(np.std(returns)), tuple(returns)
            )
        else:  # a manifest summary without the episodes (the bundle's selection.json is absent)
            prior = ArmPrior(int(row["episodes"]), float(row["mean"]), float(row.get("std") or 0.0))
        out.append((row, prior))
    return out
