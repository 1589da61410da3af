"""Policy selection: the paper's QP over error and diversity (DESIGN §4, Eq. 2–10).

Pure math on arrays (numpy, scipy, clarabel): no models, no files. Shapes: M snapshots, K sampled
states, n discrete actions, d action dimensions.

Pipeline (``select``): the ensemble action a_e(s) of all M snapshots under the configured strategy,
the indicator L_i(s) (Eq. 4), the pairwise KL_ik(s), the vectors b_i(s) (Eq. 10), the matrix
B = bᵀb/|S| (Eq. 9), the weights w = argmin wᵀBw on the simplex (Eq. 8), then the m members with
the largest w (ties to the later snapshot). The alternatives of RQ3 live in ``SELECTORS``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import clarabel
import numpy as np
from scipy import sparse

from seerl.strategies import aggregate_batch, get_strategy, strategies_for
from trainer.divergence import kl_categorical, kl_diag_gaussian, log_softmax, pairwise_kl
from trainer.types import SnapshotEvaluation

__all__ = [
    "SELECTORS",
    "SelectionResult",
    "b_matrix",
    "b_vectors",
    "default_epsilon",
    "error_indicator",
    "kl_categorical",
    "kl_diag_gaussian",
    "pairwise_kl",
    "select",
    "solve_weights",
    "top_m",
]

# Weights within this distance of each other are tied (top_m hands the tie to the later snapshot).
WEIGHT_TIE_ATOL = 1e-9
BETA_RANGE = (0.0, 10.0)
EPSILON_FRACTION = 0.01  # Eq. 4: epsilon = 0.01 x the diagonal of the action box


# --------------------------------------------------------------------------- Eq. 4, 9, 10


def default_epsilon(low: Any, high: Any, actions: np.ndarray) -> float:
    """0.01 x the Euclidean diagonal ||high - low|| of the action box (Eq. 4's epsilon).

    A dimension without finite bounds uses the spread (max - min) of the members' actions in it.
    ``actions``: (M, K, *action_shape).
    """
    flat = np.asarray(actions, dtype=np.float64).reshape(actions.shape[0] * actions.shape[1], -1)
    span = np.ptp(flat, axis=0) if flat.size else np.zeros(flat.shape[1])
    if low is not None and high is not None:
        box = np.asarray(high, np.float64) - np.asarray(low, np.float64)
        box = np.broadcast_to(box, actions.shape[2:]).reshape(-1)  # (d,)
        span = np.where(np.isfinite(box), box, span)
    return float(EPSILON_FRACTION * np.linalg.norm(span))


def matches_ensemble(
    actions: np.ndarray, ensemble_actions: np.ndarray, *, discrete: bool, epsilon: float | None
) -> np.ndarray:
    """(M, K) bool: a_i(s) == a_e(s) (discrete) or ||a_i(s) - a_e(s)||_2 < epsilon (continuous)."""
    actions = np.asarray(actions)
    n_members, n_states = actions.shape[:2]
    if discrete:
        return actions.reshape(n_members, n_states) == np.asarray(ensemble_actions).reshape(1, -1)
    diff = actions.astype(np.float64) - np.asarray(ensemble_actions, dtype=np.float64)[None]
    return np.linalg.norm(diff.reshape(n_members, n_states, -1), axis=-1) < float(epsilon)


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
        actions: (M, K) ints or (M, K, *action_shape) deterministic member actions.
        ensemble_actions: (K,) or (K, *action_shape) a_e(s).
        discrete: agreement is a_i == a_e; else ||a_i - a_e||_2 < epsilon.
        t_err: threshold; default the median of |L'| over all members and states.
        epsilon: continuous match radius; default ``default_epsilon(low, high, actions)``.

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
    actions = np.asarray(actions)
    if not discrete and epsilon is None:
        epsilon = default_epsilon(low, high, actions)
    match = matches_ensemble(actions, ensemble_actions, discrete=discrete, epsilon=epsilon)
    # Eq. 4: an error only counts when the member agrees with the ensemble
    return ((magnitude >= threshold) & match).astype(np.float64), threshold


def b_vectors(L: np.ndarray, kl: np.ndarray, beta: float) -> np.ndarray:
    """Eq. 10: b_i(s) = L_i(s) - beta/(M-1) sum_{k != i} KL_ik(s); (M, K).

    ``L`` is (M, K) (the sum over a in Eq. 10 has one term: the logged action), ``kl`` (M, M, K).
    With M = 1 there is no diversity term.
    """
    L = np.asarray(L, dtype=np.float64)
    n_members = L.shape[0]
    if n_members == 1:
        return L.copy()
    off_diagonal = kl.sum(axis=1) - kl[np.arange(n_members), np.arange(n_members)]  # (M, K)
    return L - beta / (n_members - 1) * off_diagonal


def b_matrix(b: np.ndarray) -> np.ndarray:
    """Eq. 9: B_ij = sum_s P(s) b_i(s) b_j(s) with P(s) = 1/|S|: (M, M), symmetric PSD."""
    b = np.asarray(b, dtype=np.float64)
    B = b @ b.T / b.shape[1]
    return 0.5 * (B + B.T)


# --------------------------------------------------------------------------- Eq. 8: the QP


def _objective(B: np.ndarray, w: np.ndarray) -> float:
    return float(w @ B @ w)


def _to_simplex(w: np.ndarray) -> np.ndarray | None:
    """Clip a solver's tiny negatives and renormalise; None when nothing usable is left."""
    w = np.where(np.isfinite(w), np.maximum(w, 0.0), 0.0)
    total = w.sum()
    return w / total if total > 0 else None


def _clarabel(B: np.ndarray) -> np.ndarray | None:
    """min 1/2 wᵀ(2B)w  s.t.  1ᵀw = 1 (zero cone), w >= 0 (nonnegative cone), interior point."""
    n = B.shape[0]
    P = sparse.csc_matrix(np.triu(2.0 * B))
    A = sparse.csc_matrix(np.vstack([np.ones((1, n)), -np.eye(n)]))
    b = np.concatenate([[1.0], np.zeros(n)])
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-10
    cones = [clarabel.ZeroConeT(1), clarabel.NonnegativeConeT(n)]
    solution = clarabel.DefaultSolver(P, np.zeros(n), A, b, cones, settings).solve()
    ok = str(solution.status) in ("Solved", "AlmostSolved", "SolverStatus.Solved")
    return _to_simplex(np.asarray(solution.x, dtype=np.float64)) if ok else None


def _kkt_on_support(B: np.ndarray, support: np.ndarray) -> tuple[np.ndarray, float]:
    """min wᵀBw s.t. 1ᵀw = 1 on the coordinates in `support` (others 0), exactly via lstsq.

    Stationarity 2 B_SS w_S = nu 1 with 1ᵀ w_S = 1. lstsq also handles a singular B_SS: the system
    is consistent (the objective is bounded below), and it returns a minimiser.
    """
    idx = np.flatnonzero(support)
    k = idx.size
    kkt = np.zeros((k + 1, k + 1))
    kkt[:k, :k] = 2.0 * B[np.ix_(idx, idx)]
    kkt[:k, k] = -1.0
    kkt[k, :k] = 1.0
    rhs = np.zeros(k + 1)
    rhs[k] = 1.0
    solution = np.linalg.lstsq(kkt, rhs, rcond=None)[0]
    w = np.zeros(B.shape[0])
    w[idx] = solution[:k]
    return w, float(solution[k])


def _polish(B: np.ndarray, start: np.ndarray, tol: float = 1e-9) -> np.ndarray | None:
    """Active-set refinement from a solver's support to a KKT point (machine precision).

    KKT on the simplex: g = 2Bw equals nu on the support and g_j >= nu off it, w >= 0.
    """
    n = B.shape[0]
    support = start > tol * start.max()
    for _ in range(2 * n + 2):
        w, nu = _kkt_on_support(B, support)
        if w[support].min() < -tol:  # infeasible: drop the most negative coordinate
            support[np.argmin(np.where(support, w, np.inf))] = False
            continue
        w = _to_simplex(w)
        if w is None:
            return None
        gap = 2.0 * B @ w - nu  # >= 0 off the support at an optimum
        gap[support] = np.inf
        if gap.min() >= -tol * max(1.0, abs(nu)):
            return w
        support[np.argmin(gap)] = True  # the most violated coordinate enters
    return None


def solve_weights(B: np.ndarray) -> np.ndarray:
    """Eq. 8: w = argmin wᵀBw subject to sum(w) = 1, w >= 0; (M,) feasible, never NaN.

    Clarabel (interior point) finds the optimum; an active-set polish on its support makes it exact
    (also for a singular B: few states, identical snapshots); the better of the two feasible points
    is returned, uniform weights when B is zero.
    """
    B = np.asarray(B, dtype=np.float64)
    if B.ndim != 2 or B.shape[0] != B.shape[1] or B.shape[0] == 0:
        raise ValueError(f"B must be a non-empty square (M, M) matrix; got shape {B.shape}")
    if not np.isfinite(B).all():
        raise ValueError("B contains NaN or Inf")
    n = B.shape[0]
    uniform = np.full(n, 1.0 / n)
    scale = np.abs(B).max()
    if n == 1 or scale == 0.0:
        return uniform
    Bs = 0.5 * (B + B.T) / scale  # scaling changes the objective, not the minimiser
    solver_w = _clarabel(Bs)
    polished = _polish(Bs, solver_w if solver_w is not None else uniform)
    candidates = [w for w in (polished, solver_w, uniform) if w is not None]
    return candidates[int(np.argmin([_objective(Bs, w) for w in candidates]))]


def top_m(w: np.ndarray, m: int) -> list[int]:
    """Indices of the m largest weights, ascending; weights tied within 1e-9 go to the later one."""
    w = np.asarray(w, dtype=np.float64)
    left = list(range(w.size))
    chosen: list[int] = []
    for _ in range(m):
        best = max(w[i] for i in left)
        pick = max(i for i in left if w[i] >= best - WEIGHT_TIE_ATOL)
        chosen.append(pick)
        left.remove(pick)
    return sorted(chosen)


# --------------------------------------------------------------------------- selectors


@dataclass(frozen=True)
class SelectorInput:
    """What a selector may use: the QP weights, the training returns, m and the seed."""

    w: np.ndarray  # (M,) QP solution of Eq. 8
    returns: np.ndarray  # (M,) recent training return per snapshot (NaN where unknown)
    m: int
    seed: int


def _select_qp(x: SelectorInput) -> list[int]:
    return top_m(x.w, x.m)


def _select_top_return(x: SelectorInput) -> list[int]:
    return top_m(np.nan_to_num(x.returns, nan=-np.inf), x.m)  # unknown return ranks last


def _select_last_m(x: SelectorInput) -> list[int]:
    return list(range(x.w.size - x.m, x.w.size))


def _select_all(x: SelectorInput) -> list[int]:
    return list(range(x.w.size))


def _select_random(x: SelectorInput) -> list[int]:
    rng = np.random.default_rng(x.seed)
    return sorted(int(i) for i in rng.choice(x.w.size, size=x.m, replace=False))


SELECTORS: dict[str, Callable[[SelectorInput], list[int]]] = {
    "qp": _select_qp,
    "top-return": _select_top_return,
    "last-m": _select_last_m,
    "all": _select_all,
    "random": _select_random,
}


@dataclass
class SelectionResult:
    """The outcome of selection, written to the bundle's selection.json."""

    selector: str
    strategy: str
    m: int
    beta: float
    chosen: list[int]  # selected snapshot indices (cycle - 1), ascending
    weights: np.ndarray  # (M,) member weights for the bundle: w for qp, else 1/m on the chosen
    w: np.ndarray  # (M,) QP solution of Eq. 8 (computed for every selector, for comparison)
    B: np.ndarray  # (M, M) Eq. 9
    kl_mean: np.ndarray  # (M, M) KL_ik averaged over the sampled states
    t_err: float
    epsilon: float | None  # continuous match radius of Eq. 4; None for discrete actions
    error_rate: np.ndarray  # (M,) mean over states of L_i(s)
    agreement_rate: np.ndarray  # (M,) share of states where a_i matches a_e
    returns: np.ndarray  # (M,) recent training return per snapshot
    n_states: int
    objective: float  # wᵀBw at the QP solution

    def to_json(self) -> dict[str, Any]:
        def floats(x: np.ndarray) -> list:  # JSON has no NaN/Inf: those become null
            return np.where(np.isfinite(x), x, None).tolist()

        chosen_returns = self.returns[self.chosen]
        finite = chosen_returns[np.isfinite(chosen_returns)]
        return {
            "selector": self.selector,
            "strategy": self.strategy,
            "m": self.m,
            "beta": self.beta,
            "chosen": list(self.chosen),
            "weights": floats(self.weights),
            "w": floats(self.w),
            "B": floats(self.B),
            "kl_mean": floats(self.kl_mean),
            "t_err": self.t_err,
            "epsilon": self.epsilon,
            "error_rate": floats(self.error_rate),
            "agreement_rate": floats(self.agreement_rate),
            "returns": floats(self.returns),
            "mean_return": float(finite.mean()) if finite.size else None,
            "n_states": self.n_states,
            "objective": self.objective,
        }


def validate(n_snapshots: int, m: int, beta: float, selector: str) -> None:
    """Check the user's settings against the run: ValueError with what was expected."""
    if selector not in SELECTORS:
        raise ValueError(f"unknown selector {selector!r}; choose from {sorted(SELECTORS)}")
    if n_snapshots < 1:
        raise ValueError("selection needs at least one snapshot; the run has none")
    if not 1 <= m <= n_snapshots:
        raise ValueError(
            f"members m must be in [1, M={n_snapshots}] (the run's snapshots); got {m}"
        )
    if not (BETA_RANGE[0] <= beta <= BETA_RANGE[1]):
        raise ValueError(f"beta must be in [{BETA_RANGE[0]:g}, {BETA_RANGE[1]:g}]; got {beta}")


def ensemble_actions(
    evaluations: Sequence[SnapshotEvaluation], *, strategy: str, low: Any, high: Any, seed: int
) -> np.ndarray:
    """a_e(s): all M snapshots' deterministic actions combined with `strategy` (K, ...)."""
    actions = np.stack([np.asarray(e.actions) for e in evaluations])  # (M, K, ...)
    probs = None
    if get_strategy(strategy).kind == "discrete":
        low = high = None
        if get_strategy(strategy).needs_probs:
            logits = np.stack([np.asarray(e.distribution.logits) for e in evaluations])
            probs = np.exp(log_softmax(logits.astype(np.float64)))
    return aggregate_batch(strategy, actions, low=low, high=high, probs=probs, seed=seed)


def select(
    evaluations: Sequence[SnapshotEvaluation],
    *,
    returns: Sequence[float | None],
    m: int,
    beta: float = 1.0,
    selector: str = "qp",
    strategy: str | None = None,
    low: Any = None,
    high: Any = None,
    discrete: bool,
    seed: int = 0,
    t_err: float | None = None,
    epsilon: float | None = None,
) -> SelectionResult:
    """Run the selection of DESIGN §4 on M snapshot evaluations over the same K states.

    Args:
        evaluations: per snapshot, its actions, action distribution and errors L'.
        returns: per snapshot, its recent training return (None where unknown).
        m: members to select; beta: diversity weight of Eq. 10 in [0, 10].
        selector: a key of SELECTORS; strategy: the ensemble strategy for a_e (default
            majority_vote for discrete actions, average for continuous ones).
        low, high: action bounds (continuous); discrete: the action space kind.
        seed: seeds the vote tie breaks of a_e and the random selector.
        t_err, epsilon: Eq. 4 overrides (defaults: median |L'|, 0.01 x the box diagonal).
    """
    n_members = len(evaluations)
    validate(n_members, m, beta, selector)
    if len(returns) != n_members:
        raise ValueError(f"returns has {len(returns)} entries for {n_members} snapshots")
    strategy = strategy or ("majority_vote" if discrete else "average")
    kind = "discrete" if discrete else "continuous"
    if get_strategy(strategy).kind != kind:
        raise ValueError(
            f"strategy {strategy!r} does not fit a {kind} action space; "
            f"choose from {strategies_for(kind)}"
        )
    a_e = ensemble_actions(evaluations, strategy=strategy, low=low, high=high, seed=seed)
    actions = np.stack([np.asarray(e.actions) for e in evaluations])
    errors = np.stack([np.asarray(e.errors, dtype=np.float64).reshape(-1) for e in evaluations])
    radius = None
    if not discrete:
        radius = default_epsilon(low, high, actions) if epsilon is None else float(epsilon)
    L, threshold = error_indicator(
        errors, actions, a_e, discrete=discrete, t_err=t_err, epsilon=radius
    )
    agreement = matches_ensemble(actions, a_e, discrete=discrete, epsilon=radius)
    kl = pairwise_kl([e.distribution for e in evaluations])  # (M, M, K)
    B = b_matrix(b_vectors(L, kl, beta))
    w = solve_weights(B)
    returns_arr = np.array([np.nan if r is None else float(r) for r in returns], dtype=np.float64)
    chosen = SELECTORS[selector](SelectorInput(w, returns_arr, m, seed))
    if selector == "qp":
        weights = w.copy()
    else:
        weights = np.zeros(n_members)
        weights[chosen] = 1.0 / len(chosen)
    return SelectionResult(
        selector=selector,
        strategy=strategy,
        m=len(chosen),
        beta=float(beta),
        chosen=chosen,
        weights=weights,
        w=w,
        B=B,
        kl_mean=kl.mean(axis=2),
        t_err=threshold,
        epsilon=radius,
        error_rate=L.mean(axis=1),
        agreement_rate=agreement.mean(axis=1),
        returns=returns_arr,
        n_states=int(errors.shape[1]),
        objective=_objective(B, w),
    )
