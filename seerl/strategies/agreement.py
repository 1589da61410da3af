"""How much the members agree with the ensemble's action (``agreement`` in POST /act's answer)."""

from __future__ import annotations

from typing import Any

import numpy as np

from seerl.strategies.checks import (
    check_bounds,
    check_members,
    integer_actions,
    normalise_kind,
    numeric_array,
)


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
    wanted = normalise_kind(kind)
    context = f"agreement for {wanted} actions"
    members = numeric_array(member_actions, "member_actions")
    check_members(members, wanted, context)
    chosen = numeric_array(actions, "actions")
    if chosen.shape != members.shape[1:]:
        raise ValueError(
            f"actions must have shape {members.shape[1:]} to match member_actions "
            f"{members.shape}; got {chosen.shape}"
        )
    if wanted == "discrete":
        if low is not None or high is not None:
            raise ValueError(f"{context}: low/high apply to continuous actions")
        members = integer_actions(members, "member_actions", context)
        chosen = integer_actions(chosen, "actions", context)
        return agreement_checked(wanted, members, chosen)
    low_flat, high_flat = check_bounds(low, high, members.shape[2:])
    return agreement_checked(wanted, members, chosen, low=low_flat, high=high_flat)


def agreement_checked(
    kind: str,
    members: np.ndarray,
    chosen: np.ndarray,
    *,
    low: np.ndarray | None = None,
    high: np.ndarray | None = None,
) -> np.ndarray:
    """``agreement_batch`` without the input checks, for inputs checked already (the serving path).

    ``kind`` "discrete" or "continuous"; ``members`` (m, N) int64 or (m, N, *action_shape)
    floats; ``chosen`` (N,) or (N, *action_shape); ``low``/``high`` (D,) float64 with +-inf where
    unbounded (continuous only).
    """
    if kind == "discrete":
        return (members == chosen).mean(axis=0)
    assert low is not None and high is not None
    m, n_obs = members.shape[:2]
    n_dims = low.size  # D = prod(action_shape); explicit, as -1 fails when N == 0
    flat = members.astype(np.float64).reshape(m, n_obs, n_dims)
    chosen_flat = chosen.astype(np.float64).reshape(n_obs, n_dims)
    span = high - low  # inf (or nan) where a bound is not finite
    if np.isfinite(span).all():  # a bounded box: one diagonal for every observation
        diagonal = np.sqrt((span**2).sum())
        diagonal = diagonal if diagonal > 0 else 1.0
    else:
        bounded = np.isfinite(low) & np.isfinite(high)
        extent = np.where(bounded, span, flat.max(axis=0) - flat.min(axis=0))
        diagonal = np.sqrt((extent**2).sum(axis=-1))  # (N,)
        diagonal = np.where(diagonal > 0, diagonal, 1.0)
    mean_dist = np.sqrt(((flat - chosen_flat) ** 2).sum(axis=-1)).mean(axis=0)  # (N,)
    return np.minimum(np.maximum(1.0 - mean_dist / diagonal, 0.0), 1.0)  # clip to [0, 1]


def agreement(
    kind: str, member_actions: Any, action: Any, *, low: Any = None, high: Any = None
) -> float:
    """agreement_batch for one observation: member_actions (m,) or (m, *action_shape)."""
    members = numeric_array(member_actions, "member_actions")
    if members.ndim < 1:
        raise ValueError(f"member_actions must have shape (m, ...); got {members.shape}")
    chosen = np.asarray(action)
    return float(agreement_batch(kind, members[:, None], chosen[None], low=low, high=high)[0])
