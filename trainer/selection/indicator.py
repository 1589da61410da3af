"""Eq. 4: which member errors count. L_i(s) = 1 when |L'_i(s)| >= T_err and member i's action
matches the ensemble's (docs/selection.md).

Continuous actions match when ||a_i - a_e||_2 < epsilon on actions rescaled to [-1, 1] per
dimension by the action box, epsilon = 0.01 by default, as in the paper. Pure numpy.
"""

from __future__ import annotations

from typing import Any

import numpy as np

DEFAULT_EPSILON = 0.01  # Eq. 4 (paper): ||a_i - a_e|| < epsilon on actions rescaled to [-1, 1]


def check_epsilon(epsilon: float) -> float:
    """Eq. 4's match radius as a float; ValueError unless finite and > 0."""
    value = float(epsilon)
    if not np.isfinite(value) or value <= 0.0:
        raise ValueError(
            f"epsilon must be a finite distance > 0 on actions rescaled to [-1, 1]; got {epsilon}"
        )
    return value


def action_half_range(low: Any, high: Any, actions: np.ndarray) -> np.ndarray:
    """(d,) half-width (high - low) / 2 of each action dimension, the scale of Eq. 4's distance.

    Dividing a difference of env-unit actions by it gives the difference of the actions rescaled
    to [-1, 1] per dimension (a = low -> -1, a = high -> +1). A dimension without finite bounds
    (or with no bounds given) takes half the spread (max - min) of ``actions`` in it
    ((N, *action_shape): the actions compared); a dimension of zero width gets 1 (no difference is
    possible in it).
    """
    actions = np.asarray(actions, dtype=np.float64)
    flat = actions.reshape(actions.shape[0], -1) if actions.ndim > 1 else actions.reshape(-1, 1)
    spread = np.ptp(flat, axis=0) if flat.shape[0] else np.zeros(flat.shape[1])
    width = spread
    if low is not None and high is not None:
        box = np.asarray(high, np.float64) - np.asarray(low, np.float64)
        box = np.broadcast_to(box, actions.shape[1:] or (1,)).reshape(-1)  # (d,)
        width = np.where(np.isfinite(box), box, spread)
    half = width / 2.0
    return np.where(half > 0, half, 1.0)


def matches_ensemble(
    actions: np.ndarray,
    ensemble_actions: np.ndarray,
    *,
    discrete: bool,
    epsilon: float | None = None,
    low: Any = None,
    high: Any = None,
) -> np.ndarray:
    """(M, K) bool: a_i(s) == a_e(s) (discrete), else ||a_i(s) - a_e(s)||_2 < epsilon with both
    rescaled to [-1, 1] per dimension by the action box ``low``/``high`` (Eq. 4, as the paper)."""
    actions = np.asarray(actions)
    n_members, n_states = actions.shape[:2]
    if discrete:
        return actions.reshape(n_members, n_states) == np.asarray(ensemble_actions).reshape(1, -1)
    radius = check_epsilon(DEFAULT_EPSILON if epsilon is None else epsilon)
    a_e = np.asarray(ensemble_actions, dtype=np.float64)
    members = actions.astype(np.float64)
    half = action_half_range(
        low, high, np.concatenate([members.reshape(-1, *members.shape[2:]), a_e])
    )
    diff = (members - a_e[None]).reshape(n_members, n_states, -1) / half  # rescaled units
    return np.linalg.norm(diff, axis=-1) < radius


def error_indicator(
    errors: np.ndarray,
    actions: np.ndarray,
    ensemble_actions: np.ndarray,
    *,
    discrete: bool,
    t_err: float | None = None,
    epsilon: float | None = None,
    low: Any = None,
    high: Any = None,
) -> tuple[np.ndarray, float]:
    """Eq. 4: L_i(s) = 1 where |L'_i(s)| >= T_err and member i agrees with the ensemble, else 0.

    Args:
        errors: (M, K) the learners' total errors L'.
        actions: (M, K) ints or (M, K, *action_shape) deterministic member actions (env units).
        ensemble_actions: (K,) or (K, *action_shape) a_e(s).
        discrete: agreement is a_i == a_e; else ||a_i - a_e||_2 < epsilon on actions rescaled
            to [-1, 1] per dimension with the action box ``low``/``high``.
        t_err: threshold; default the median of |L'| over all members and states.
        epsilon: continuous match radius; default ``DEFAULT_EPSILON`` (0.01, the paper's).

    Returns:
        (L of shape (M, K) in {0., 1.}, the T_err used).
    """
    errors = np.asarray(errors, dtype=np.float64)
    if errors.ndim != 2:
        raise ValueError(f"errors must have shape (M, K); got {errors.shape}")
    if np.isnan(errors).any():
        raise ValueError("errors L' contain NaN; a snapshot's networks produced NaN outputs")
    magnitude = np.abs(errors)
    threshold = float(np.median(magnitude)) if t_err is None else float(t_err)
    match = matches_ensemble(
        actions, ensemble_actions, discrete=discrete, epsilon=epsilon, low=low, high=high
    )
    # Eq. 4: an error only counts when the member agrees with the ensemble
    return ((magnitude >= threshold) & match).astype(np.float64), threshold
