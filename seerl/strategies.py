"""Ensemble strategies: combine the m member actions for an observation into one (DESIGN §5).

Each strategy is a pure kernel vectorised over a batch of N observations; ``aggregate_batch``
checks the inputs, runs the kernel and clips continuous results to the action bounds.
``aggregate`` is the same for a single observation. The only randomness is the tie break of the
discrete votes, drawn from ``np.random.default_rng(seed)``, so every result is deterministic given
the seed.

Shapes: m members, N observations, action_shape S (continuous) flattened to D = prod(S) inside the
kernels.
"""

from __future__ import annotations

import numbers
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

__all__ = [
    "STRATEGIES",
    "Context",
    "Strategy",
    "aggregate",
    "aggregate_batch",
    "agreement",
    "agreement_batch",
    "get_strategy",
    "strategies_for",
]

Kind = Literal["discrete", "continuous"]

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
    rng: np.random.Generator  # np.random.default_rng(seed): used only to break vote ties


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
    bins: int = ctx.params["bins"]
    lo = np.where(np.isfinite(ctx.low), ctx.low, actions.min(axis=0))  # (N, D)
    hi = np.where(np.isfinite(ctx.high), ctx.high, actions.max(axis=0))
    span = hi - lo
    with np.errstate(divide="ignore", invalid="ignore"):
        pos = np.floor((actions - lo) / span * bins)  # (m, N, D)
    # A zero (or inverted) range puts every member in one bin: the result is their mean.
    idx = np.clip(np.where(span > 0, pos, 0.0), 0, bins - 1).astype(np.intp)
    in_bin = idx[..., None] == np.arange(bins)  # (m, N, D, bins)
    counts = in_bin.sum(axis=0)  # (N, D, bins)
    top = counts == counts.max(axis=-1, keepdims=True)
    in_top = (in_bin & top).any(axis=-1)  # (m, N, D): member lies in a most populated bin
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


def _normalise_kind(kind: str) -> Kind:
    lowered = kind.lower() if isinstance(kind, str) else kind
    if lowered == "discrete":
        return "discrete"
    if lowered in ("continuous", "box"):
        return "continuous"
    raise ValueError(f"unknown action kind {kind!r}; expected 'discrete', 'continuous' or 'box'")


def strategies_for(kind: str) -> list[str]:
    """Names of the strategies that fit an action kind: "discrete", or "continuous" / "box"."""
    wanted = _normalise_kind(kind)
    return [name for name, s in STRATEGIES.items() if s.kind == wanted]


def _numeric_array(value: Any, what: str) -> np.ndarray:
    try:
        array = np.asarray(value)
    except ValueError as err:  # e.g. ragged nested lists
        raise ValueError(f"{what} must be a rectangular numeric array: {err}") from None
    if array.dtype == np.bool_ or not (
        np.issubdtype(array.dtype, np.integer) or np.issubdtype(array.dtype, np.floating)
    ):
        raise ValueError(f"{what} must hold integers or floats; got dtype {array.dtype}")
    if np.issubdtype(array.dtype, np.floating) and not np.isfinite(array).all():
        raise ValueError(f"{what} must be finite; got NaN or inf")
    return array


def _integer_actions(value: Any, what: str, context: str) -> np.ndarray:
    """Integer actions as int64; floats are accepted only when every value is a whole number."""
    array = _numeric_array(value, what)
    # 2**62 keeps whole floats well inside int64, where the cast below is exact.
    whole = (array == np.round(array)) & (np.abs(array) < 2.0**62)
    if np.issubdtype(array.dtype, np.floating) and not whole.all():
        raise ValueError(
            f"{context} needs integer actions; got non-integer floats in {what} "
            f"(continuous strategies: {strategies_for('continuous')})"
        )
    return array.astype(np.int64)


def _resolve_params(strategy: Strategy, params: Mapping[str, Any] | None) -> dict[str, Any]:
    if params is None:
        return dict(strategy.params)
    if not isinstance(params, Mapping):
        raise ValueError(f"params must be a mapping; got {type(params).__name__}")
    unknown = sorted(set(params) - set(strategy.params))
    if unknown:
        accepted = sorted(strategy.params) or "no params"
        raise ValueError(f"strategy {strategy.name!r} accepts {accepted}; got unknown {unknown}")
    resolved = {**strategy.params, **params}
    if "bins" in resolved:
        bins = resolved["bins"]
        if isinstance(bins, bool) or not isinstance(bins, numbers.Integral) or bins < 1:
            raise ValueError(f"bins must be an int >= 1; got {bins!r}")
        resolved["bins"] = int(bins)
    if "h" in resolved:
        h = resolved["h"]
        if isinstance(h, bool) or not isinstance(h, numbers.Real) or not np.isfinite(h) or h <= 0:
            raise ValueError(f"h must be a finite float > 0; got {h!r}")
        resolved["h"] = float(h)
    return resolved


def _check_probs(probs: Any, m: int, n_obs: int) -> np.ndarray:
    array = _numeric_array(probs, "probs").astype(np.float64)
    if array.ndim != 3 or array.shape[:2] != (m, n_obs) or array.shape[2] == 0:
        raise ValueError(
            f"probs must have shape (m, N, n_actions) = ({m}, {n_obs}, n_actions >= 1) to match "
            f"the member actions; got {array.shape}"
        )
    return array


def _check_weights(weights: Any, m: int) -> np.ndarray | None:
    if weights is None:
        return None
    array = _numeric_array(weights, "weights").astype(np.float64)
    if array.shape != (m,):
        raise ValueError(f"weights must have shape (m,) = ({m},); got {array.shape}")
    if (array < 0).any():
        raise ValueError(f"weights must be >= 0; got {array.tolist()}")
    return array


def _check_bound(bound: Any, what: str, action_shape: tuple[int, ...], fill: float) -> np.ndarray:
    """A bound as a flat (D,) float64 array; None means unbounded (filled with +-inf)."""
    if bound is None:
        return np.full(int(np.prod(action_shape)), fill)
    array = np.asarray(bound, dtype=np.float64)
    if array.shape != action_shape:
        raise ValueError(f"{what} must have the action shape {action_shape}; got {array.shape}")
    if np.isnan(array).any():
        raise ValueError(f"{what} must not contain NaN (use +-inf for an unbounded dimension)")
    return array.reshape(-1)


def _check_bounds(
    low: Any, high: Any, action_shape: tuple[int, ...]
) -> tuple[np.ndarray, np.ndarray]:
    low_flat = _check_bound(low, "low", action_shape, -np.inf)
    high_flat = _check_bound(high, "high", action_shape, np.inf)
    if (low_flat > high_flat).any():
        raise ValueError("low must be <= high in every action dimension")
    return low_flat, high_flat


def _check_members(array: np.ndarray, kind: Kind, context: str) -> None:
    if kind == "discrete" and array.ndim != 2:
        raise ValueError(
            f"{context} expects member_actions of shape (m, N) (members, observations); "
            f"got shape {array.shape}"
        )
    if kind == "continuous" and array.ndim < 2:
        raise ValueError(
            f"{context} expects member_actions of shape (m, N, *action_shape) (members, "
            f"observations, action dims); got shape {array.shape}"
        )
    if array.shape[0] == 0:
        raise ValueError(f"{context} needs at least one member; got an empty member set (m == 0)")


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
    resolved = _resolve_params(strategy, params)
    actions = _numeric_array(member_actions, "member_actions")
    _check_members(actions, strategy.kind, context)
    m, n_obs = actions.shape[:2]
    checked_weights = _check_weights(weights, m)
    rng = np.random.default_rng(seed)

    if strategy.kind == "discrete":
        if low is not None or high is not None:
            raise ValueError(f"{context} is discrete; low/high apply to continuous strategies")
        if strategy.needs_probs and probs is None:
            raise ValueError(f"{context} needs probs of shape (m, N, n_actions); got None")
        ctx = Context(
            low=np.empty(0),
            high=np.empty(0),
            probs=None if probs is None else _check_probs(probs, m, n_obs),
            weights=checked_weights,
            params=resolved,
            rng=rng,
        )
        return strategy.fn(_integer_actions(actions, "member_actions", context), ctx)

    if probs is not None:
        raise ValueError(f"{context} is continuous; probs apply to discrete strategies")
    action_shape = actions.shape[2:]
    low_flat, high_flat = _check_bounds(low, high, action_shape)
    out_dtype = actions.dtype if np.issubdtype(actions.dtype, np.floating) else np.float32
    ctx = Context(low_flat, high_flat, None, checked_weights, resolved, rng)
    flat = actions.astype(np.float64).reshape(m, n_obs, -1)  # (m, N, D)
    result = np.clip(strategy.fn(flat, ctx), low_flat, high_flat)  # (N, D)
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
    actions = _numeric_array(member_actions, "member_actions")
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


def agreement_batch(
    kind: str, member_actions: Any, actions: Any, *, low: Any = None, high: Any = None
) -> np.ndarray:
    """How far the members agree with the returned actions, in [0, 1], per observation: (N,).

    Discrete: the share of members that chose the returned action. Continuous: 1 minus the members'
    mean Euclidean distance to the returned action over the diagonal of the action box, clipped to
    [0, 1]. A dimension without finite bounds uses the extent of the members' own actions instead;
    a zero diagonal is replaced by 1.

    Args:
        kind: "discrete", or "continuous" / "box".
        member_actions: (m, N) integers or (m, N, *action_shape) numbers, as for aggregate_batch.
        actions: the ensemble's actions, (N,) or (N, *action_shape).
        low, high: action bounds of shape action_shape (continuous only).
    """
    wanted = _normalise_kind(kind)
    context = f"agreement for {wanted} actions"
    members = _numeric_array(member_actions, "member_actions")
    _check_members(members, wanted, context)
    m, n_obs = members.shape[:2]
    chosen = _numeric_array(actions, "actions")
    if chosen.shape != members.shape[1:]:
        raise ValueError(
            f"actions must have shape {members.shape[1:]} to match member_actions "
            f"{members.shape}; got {chosen.shape}"
        )
    if wanted == "discrete":
        if low is not None or high is not None:
            raise ValueError(f"{context}: low/high apply to continuous actions")
        members = _integer_actions(members, "member_actions", context)
        chosen = _integer_actions(chosen, "actions", context)
        return (members == chosen).mean(axis=0)

    low_flat, high_flat = _check_bounds(low, high, members.shape[2:])
    flat = members.astype(np.float64).reshape(m, n_obs, -1)  # (m, N, D)
    chosen_flat = chosen.astype(np.float64).reshape(n_obs, -1)  # (N, D)
    bounded = np.isfinite(low_flat) & np.isfinite(high_flat)
    extent = np.where(bounded, high_flat - low_flat, flat.max(axis=0) - flat.min(axis=0))
    diagonal = np.sqrt((extent**2).sum(axis=-1))  # (N,)
    diagonal = np.where(diagonal > 0, diagonal, 1.0)
    mean_dist = np.sqrt(((flat - chosen_flat) ** 2).sum(axis=-1)).mean(axis=0)  # (N,)
    return np.clip(1.0 - mean_dist / diagonal, 0.0, 1.0)


def agreement(
    kind: str, member_actions: Any, action: Any, *, low: Any = None, high: Any = None
) -> float:
    """agreement_batch for one observation: member_actions (m,) or (m, *action_shape)."""
    members = _numeric_array(member_actions, "member_actions")
    if members.ndim < 1:
        raise ValueError(f"member_actions must have shape (m, ...); got {members.shape}")
    chosen = np.asarray(action)
    return float(agreement_batch(kind, members[:, None], chosen[None], low=low, high=high)[0])
