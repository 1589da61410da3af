"""Ensemble strategies: combine the m member actions for an observation into one (docs/architecture.md).

Each strategy is a pure kernel vectorised over a batch of N observations; ``aggregate_batch``
checks the inputs, runs the kernel and clips continuous results to the action bounds.
``aggregate`` is the same for a single observation. The only randomness is the tie break of the
discrete votes, drawn from ``np.random.default_rng(seed)``, so every result is deterministic given
the seed.

Shapes: m members, N observations, action_shape S (continuous) flattened to D = prod(S) inside the
kernels.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from seerl.agreement import agreement, agreement_batch
from seerl.strategy_checks import (
    Kind,
    check_bounds,
    check_members,
    check_probs,
    check_weights,
    integer_actions,
    normalise_kind,
    numeric_array,
    resolve_params,
)

__all__ = [
    "STRATEGIES",
    "Context",
    "Strategy",
    "aggregate",
    "aggregate_batch",
    "aggregate_checked",
    "agreement",
    "agreement_batch",
    "get_strategy",
    "strategies_for",
]


# Ties of float scores (soft_vote's mean probabilities, density's d_i) are decided with this
# relative tolerance, so a different summation order cannot turn a tie into a win.
_TIE_RTOL = 1e-9


@dataclass(frozen=True)
class Context:
    """What a kernel may use besides the member actions; built and checked by aggregate_batch."""

    low: np.ndarray  # (D,) float64, -inf where unbounded; empty for discrete strategies
    high: np.ndarray  # (D,) float64, +inf where unbounded; empty for discrete strategies
    probs: np.ndarray | None  # (m, N, n_actions) float64, discrete strategies only
    weights: np.ndarray | None  # (m,) float64 >= 0: the members' selection weights
    params: Mapping[str, Any]  # the strategy's defaults updated with the caller's params
    seed: int | None = None  # seeds ``rng``

    @cached_property
    def rng(self) -> np.random.Generator:
        """np.random.default_rng(seed), built on first use (only vote tie breaks draw from it)."""
        return np.random.default_rng(self.seed)


# A kernel gets checked actions, (m, N) int64 (discrete) or (m, N, D) float64 (continuous), and
# returns (N,) int64 or (N, D) float64 (unclipped).
Kernel = Callable[[np.ndarray, Context], np.ndarray]


@dataclass(frozen=True)
class Strategy:
    """A registered ensemble strategy: its name, the action kind it fits, and its kernel."""

    name: str
    kind: Kind
    params: dict[str, Any] = field(hash=False)  # defaults; callers override them per request
    description: str
    fn: Kernel = field(repr=False)  # the batched kernel; call it through aggregate_batch
    needs_probs: bool = False  # True when the members' action probabilities are required


# --------------------------------------------------------------------------- shared math


def _sorted_sum(x: np.ndarray) -> np.ndarray:
    """Sum over members (axis 0) in sorted order, so the result is independent of member order."""
    return np.sort(x, axis=0).sum(axis=0)


def _member_mean(actions: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted mean over members of (m, N, D) actions; w broadcasts to (m, N, D), zero = left out.

    The mean is taken about the smallest included member and summed in sorted order: all-equal
    members then give back their action exactly, and permuting members changes nothing.
    """
    w = np.broadcast_to(w, actions.shape)
    included = w > 0
    ref = np.where(included, actions, np.inf).min(axis=0)  # (N, D)
    dev = np.where(included, actions - ref, 0.0)
    return ref + _sorted_sum(w * dev) / _sorted_sum(w)


def _uniform_index(rng: np.random.Generator, n_tied: np.ndarray) -> np.ndarray:
    """For each observation a uniform index in [0, n_tied); one draw per observation always."""
    k = (rng.random(n_tied.shape[0]) * n_tied).astype(np.int64)
    return np.minimum(k, n_tied - 1)


# --------------------------------------------------------------------------- discrete kernels


def _majority_vote(actions: np.ndarray, ctx: Context) -> np.ndarray:
    """Eq. 11: the most frequent member action; a tie goes uniformly at random to a tied action."""
    m, n_obs = actions.shape
    votes = np.zeros((m, n_obs), dtype=np.int64)  # votes[i, n]: members agreeing with member i
    for j in range(m):
        votes += actions == actions[j]
    top = votes == votes.max(axis=0)  # (m, N): members holding a most-voted action
    top_votes = votes.max(axis=0)  # every tied action has exactly this many members
    n_tied = top.sum(axis=0) // top_votes
    # Sorting the tied actions makes the pick depend on the seed, not on the order of members.
    sentinel = np.iinfo(np.int64).max
    tied_sorted = np.sort(np.where(top, actions, sentinel), axis=0)
    k = _uniform_index(ctx.rng, n_tied)
    return tied_sorted[k * top_votes, np.arange(n_obs)]


def _soft_vote(actions: np.ndarray, ctx: Context) -> np.ndarray:
    """Argmax of the members' mean action probabilities; ties broken as in majority_vote."""
    assert ctx.probs is not None  # aggregate_batch refuses soft_vote without probs
    mean_probs = _sorted_sum(ctx.probs) / ctx.probs.shape[0]  # (N, n_actions)
    best = mean_probs.max(axis=-1, keepdims=True)
    tied = np.isclose(mean_probs, best, rtol=_TIE_RTOL, atol=0.0)  # (N, n_actions)
    k = _uniform_index(ctx.rng, tied.sum(axis=-1))
    rank = np.cumsum(tied, axis=-1) - 1  # rank of each tied action among the tied, in index order
    return np.argmax(tied & (rank == k[:, None]), axis=-1).astype(np.int64)


# --------------------------------------------------------------------------- continuous kernels


def _average(actions: np.ndarray, ctx: Context) -> np.ndarray:
    """Plain mean of the member actions."""
    return _member_mean(actions, np.ones((actions.shape[0], 1, 1)))


def _binning(actions: np.ndarray, ctx: Context) -> np.ndarray:
    """Per dimension, the mean of the members in the most populated of `bins` equal bins.

    The range of dimension d is [low_d, high_d], or the members' own min/max for this observation
    where a bound is not finite. A value equal to high (or beyond the range) falls in the edge bin;
    bins tied for most members pool their members.
    """
    # Past 2**53 bins a bin is narrower than a float's resolution of the range: the same bins.
    bins = float(min(ctx.params["bins"], 2**53))
    lo = np.where(np.isfinite(ctx.low), ctx.low, actions.min(axis=0))  # (N, D)
    hi = np.where(np.isfinite(ctx.high), ctx.high, actions.max(axis=0))
    span = hi - lo
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        pos = np.floor((actions - lo) / span * bins)  # (m, N, D)
    # A zero (or inverted) range puts every member in one bin: the result is their mean.
    idx = np.clip(np.where(span > 0, pos, 0.0), 0.0, bins - 1.0)  # (m, N, D) bin of each member
    # Only occupied bins can be the most populated, so count each member's bin-mates instead of
    # every bin: memory and time stay (m, N, D) whatever `bins` a request asks for.
    counts = np.zeros(idx.shape, dtype=np.int64)
    for j in range(idx.shape[0]):
        counts += idx == idx[j]
    in_top = counts == counts.max(axis=0)  # (m, N, D): member lies in a most populated bin
    return _member_mean(actions, in_top.astype(np.float64))


def _density(actions: np.ndarray, ctx: Context) -> np.ndarray:
    """DBS, Eq. 12: the member action of highest density d_i = sum_j exp(-||a_i - a_j||^2 / h^2).

    Ties (relative tolerance 1e-9) go to the member with the larger selection weight, then to the
    later member index.
    """
    h: float = ctx.params["h"]
    m, n_obs, _ = actions.shape
    density = np.zeros((m, n_obs))
    for j in range(m):  # one member at a time keeps memory at (m, N, D), not (m, m, N, D)
        sq_dist = ((actions - actions[j]) ** 2).sum(axis=-1)  # (m, N)
        # Divide by h twice: h**2 underflows to 0 for tiny h, which would make 0/0 = nan.
        density += np.exp(-(sq_dist / h) / h)
    tied = np.isclose(density, density.max(axis=0), rtol=_TIE_RTOL, atol=0.0)  # (m, N)
    if ctx.weights is not None:
        tied_weight = np.where(tied, ctx.weights[:, None], -np.inf)
        tied &= tied_weight == tied_weight.max(axis=0)
    winner = m - 1 - np.argmax(tied[::-1], axis=0)  # the last tied member
    return actions[winner, np.arange(n_obs)]


def _elimination(actions: np.ndarray, ctx: Context) -> np.ndarray:
    """STE: drop the member farthest from the mean of those left until two remain; their mean.

    Equal distances drop the lexicographically largest action, so member order does not matter.
    """
    m, n_obs, n_dims = actions.shape
    alive = np.ones((m, n_obs, 1))
    for _ in range(m - 2):
        centre = _member_mean(actions, alive)  # (N, D)
        # Squared distance orders members as the Euclidean one does, without a sqrt.
        sq_dist = np.where(alive[..., 0] > 0, ((actions - centre) ** 2).sum(axis=-1), -np.inf)
        farthest = sq_dist == sq_dist.max(axis=0)  # (m, N)
        for d in range(n_dims):
            value = np.where(farthest, actions[..., d], -np.inf)
            farthest &= value == value.max(axis=0)
        alive[np.argmax(farthest, axis=0), np.arange(n_obs)] = 0.0
    return _member_mean(actions, alive)


def _weighted_average(actions: np.ndarray, ctx: Context) -> np.ndarray:
    """sum_i w_i a_i / sum_i w_i; no weights, or weights summing to 0, give the plain mean."""
    w = ctx.weights
    if w is None or not w.any():
        return _average(actions, ctx)
    # Scaling by the largest weight changes nothing but keeps w * a away from under/overflow.
    return _member_mean(actions, (w / w.max())[:, None, None])


STRATEGIES: dict[str, Strategy] = {
    s.name: s
    for s in (
        Strategy(
            "majority_vote",
            "discrete",
            {},
            "most frequent member action (Eq. 11); ties broken at random from the seed",
            _majority_vote,
        ),
        Strategy(
            "soft_vote",
            "discrete",
            {},
            "argmax of the members' mean action probabilities; ties broken at random from the seed",
            _soft_vote,
            needs_probs=True,
        ),
        Strategy("average", "continuous", {}, "mean of the member actions", _average),
        Strategy(
            "binning",
            "continuous",
            {"bins": 5},
            "per dimension, mean of the members in the most populated of `bins` equal bins",
            _binning,
        ),
        Strategy(
            "density",
            "continuous",
            {"h": 1e-4},
            "member action of highest density exp(-||a_i - a_j||^2 / h^2) (DBS, Eq. 12)",
            _density,
        ),
        Strategy(
            "elimination",
            "continuous",
            {},
            "drop the action farthest from the mean until two remain; their mean (STE)",
            _elimination,
        ),
        Strategy(
            "weighted_average",
            "continuous",
            {},
            "mean of the member actions weighted by their selection weights",
            _weighted_average,
        ),
    )
}


# --------------------------------------------------------------------------- checks


def get_strategy(name: str) -> Strategy:
    """The registered strategy called `name`; ValueError listing the known names otherwise."""
    if not isinstance(name, str) or name not in STRATEGIES:
        raise ValueError(f"unknown strategy {name!r}; choose from {sorted(STRATEGIES)}")
    return STRATEGIES[name]


def strategies_for(kind: str) -> list[str]:
    """Names of the strategies that fit an action kind: "discrete", or "continuous" / "box"."""
    wanted = normalise_kind(kind)
    return [name for name, s in STRATEGIES.items() if s.kind == wanted]


# --------------------------------------------------------------------------- public API


def aggregate_batch(
    name: str,
    member_actions: Any,
    *,
    low: Any = None,
    high: Any = None,
    probs: Any = None,
    weights: Any = None,
    params: Mapping[str, Any] | None = None,
    seed: int | None = None,
) -> np.ndarray:
    """Combine the members' actions for a batch of N observations with strategy `name`.

    Args:
        name: a key of STRATEGIES.
        member_actions: (m, N, *action_shape) numbers for continuous strategies, (m, N) integers
            for discrete ones.
        low, high: action bounds of shape action_shape (continuous only); a continuous result is
            clipped to them. None or +-inf means unbounded.
        probs: (m, N, n_actions) action probabilities (discrete only; required by soft_vote).
        weights: (m,) selection weights >= 0 (used by density's tie break and weighted_average).
        params: overrides of the strategy's defaults, e.g. {"bins": 10} or {"h": 1e-3}.
        seed: seeds np.random.default_rng, which breaks vote ties.

    Returns:
        (N, *action_shape) in the input's float dtype (float32 for integer input), or (N,) int64.
    """
    strategy = get_strategy(name)
    context = f"strategy {name!r}"
    resolved = resolve_params(strategy, params)
    actions = numeric_array(member_actions, "member_actions")
    check_members(actions, strategy.kind, context)
    m, n_obs = actions.shape[:2]
    checked_weights = check_weights(weights, m)

    if strategy.kind == "discrete":
        if low is not None or high is not None:
            raise ValueError(f"{context} is discrete; low/high apply to continuous strategies")
        if strategy.needs_probs and probs is None:
            raise ValueError(f"{context} needs probs of shape (m, N, n_actions); got None")
        return aggregate_checked(
            strategy,
            integer_actions(actions, "member_actions", context),
            probs=None if probs is None else check_probs(probs, m, n_obs),
            weights=checked_weights,
            params=resolved,
            seed=seed,
        )
    if probs is not None:
        raise ValueError(f"{context} is continuous; probs apply to discrete strategies")
    low_flat, high_flat = check_bounds(low, high, actions.shape[2:])
    return aggregate_checked(
        strategy,
        actions,
        low=low_flat,
        high=high_flat,
        weights=checked_weights,
        params=resolved,
        seed=seed,
    )


_NO_BOUNDS = np.empty(0)


def aggregate_checked(
    strategy: Strategy,
    actions: np.ndarray,
    *,
    low: np.ndarray = _NO_BOUNDS,
    high: np.ndarray = _NO_BOUNDS,
    probs: np.ndarray | None = None,
    weights: np.ndarray | None = None,
    params: Mapping[str, Any],
    seed: int | None = None,
) -> np.ndarray:
    """The kernel of ``aggregate_batch`` for inputs that were checked already; no checks here.

    For callers that validate once and aggregate often (``seerl.combine`` on the serving path):
    ``actions`` (m, N) int64 (discrete) or (m, N, *action_shape) floats (continuous, N >= 0);
    ``low``/``high`` (D,) float64 with +-inf where unbounded (continuous only); ``probs``
    (m, N, n_actions) float64 or None; ``weights`` (m,) float64 >= 0 or None; ``params`` resolved
    by ``resolve_params(strategy, ...)``. Wrong inputs give wrong answers, not errors: anything
    that did not come through those checks goes through ``aggregate_batch``.
    """
    ctx = Context(low, high, probs, weights, params, seed)
    if strategy.kind == "discrete":
        return strategy.fn(actions, ctx)
    m, n_obs = actions.shape[:2]
    action_shape = actions.shape[2:]
    out_dtype = actions.dtype if np.issubdtype(actions.dtype, np.floating) else np.float32
    flat = actions.astype(np.float64).reshape(m, n_obs, low.size)  # D explicit: N may be 0
    result = np.minimum(np.maximum(strategy.fn(flat, ctx), low), high)  # clip, (N, D)
    return result.reshape((n_obs, *action_shape)).astype(out_dtype)


def aggregate(
    name: str,
    member_actions: Any,
    *,
    low: Any = None,
    high: Any = None,
    probs: Any = None,
    weights: Any = None,
    params: Mapping[str, Any] | None = None,
    seed: int | None = None,
) -> np.ndarray:
    """Combine the members' actions for one observation; aggregate_batch with N = 1.

    Args:
        member_actions: (m, *action_shape) numbers (continuous) or (m,) integers (discrete).
        probs: (m, n_actions) action probabilities (discrete only; required by soft_vote).
        The other arguments are as in aggregate_batch.

    Returns:
        One action: shape action_shape (continuous) or a 0-d int64 array (discrete).
    """
    strategy = get_strategy(name)
    actions = numeric_array(member_actions, "member_actions")
    wrong_ndim = actions.ndim != 1 if strategy.kind == "discrete" else actions.ndim < 1
    if wrong_ndim:
        expected = "(m,)" if strategy.kind == "discrete" else "(m, *action_shape)"
        raise ValueError(
            f"strategy {name!r} expects member_actions of shape {expected} for one observation; "
            f"got shape {actions.shape}"
        )
    if probs is not None:
        probs = np.asarray(probs)
        if probs.ndim != 2:
            raise ValueError(f"probs must have shape (m, n_actions); got {probs.shape}")
        probs = probs[:, None]
    batched = aggregate_batch(
        name,
        actions[:, None],
        low=low,
        high=high,
        probs=probs,
        weights=weights,
        params=params,
        seed=seed,
    )
    return batched[0, ...]  # the Ellipsis keeps a 0-d array (not a numpy scalar) for discrete
