"""Policy selection: the paper's QP over error and diversity (Eq. 2–10; docs/selection.md).

Pure math on arrays (numpy; the QP solver is ``trainer.selection.qp``): no models, no files. Shapes: M
snapshots, K sampled states, n discrete actions, d action dimensions.

Pipeline (``select``): the ensemble action a_e(s) of all M snapshots under the configured strategy,
the indicator L_i(s) (Eq. 4), the pairwise KL_ik(s), the vectors b_i(s) (Eq. 10), the matrix
B = bᵀb/|S| (Eq. 9), the weights w = argmin wᵀBw on the simplex (Eq. 8), then the m members with
the largest w (ties to the later snapshot). ``qp-diverse`` solves the convex variant of
``diverse_weights`` instead; ``eval-return`` (the default of a run) takes the m snapshots with
the highest measured return; the other alternatives of RQ3 live in ``SELECTORS``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from seerl.default_answer import fallback_strategy
from seerl.strategies import aggregate_batch, get_strategy, strategies_for
from trainer.selection.divergence import kl_categorical, kl_diag_gaussian, log_softmax, pairwise_kl
from trainer.selection.indicator import (
    DEFAULT_EPSILON,
    action_half_range,
    check_epsilon,
    error_indicator,
    matches_ensemble,
)
from trainer.selection.qp import objective, solve_simplex_qp, solve_weights
from trainer.selection.selectors import SELECTORS, WEIGHT_TIE_ATOL, SelectorInput, top_m
from trainer.types import SnapshotEvaluation

__all__ = [
    "SELECTORS",
    "WEIGHT_TIE_ATOL",
    "SelectionResult",
    "SelectorInput",
    "action_half_range",
    "b_matrix",
    "b_vectors",
    "diverse_weights",
    "diversity_scores",
    "error_cooccurrence",
    "error_indicator",
    "kl_categorical",
    "kl_diag_gaussian",
    "matches_ensemble",
    "pairwise_kl",
    "select",
    "solve_weights",
    "top_m",
]

BETA_RANGE = (0.0, 10.0)
DIVERSE_RIDGE = 1.0  # lambda of qp-diverse: E's entries are rates in [0, 1], so is lambda


# --------------------------------------------------------------------------- Eq. 9, 10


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


# --------------------------------------------------------------------------- qp-diverse


def error_cooccurrence(L: np.ndarray) -> np.ndarray:
    """E = L Lᵀ / |S| (M, M): E_ii the share of states where member i's error counts (Eq. 4),
    E_ik the share where i's and k's count together. PSD: xᵀEx = ||Lᵀx||² / |S| >= 0."""
    L = np.asarray(L, dtype=np.float64)
    E = L @ L.T / L.shape[1]
    return 0.5 * (E + E.T)


def diversity_scores(kl_mean: np.ndarray) -> np.ndarray:
    """k_i = 1/(M-1) sum_{k != i} (KL_ik + KL_ki) / 2 over the state-averaged KL (M, M) -> (M,).

    Member i's mean symmetric divergence from the others; zero for M = 1.
    """
    kl_mean = np.asarray(kl_mean, dtype=np.float64)
    n_members = kl_mean.shape[0]
    if n_members == 1:
        return np.zeros(1)
    symmetric = 0.5 * (kl_mean + kl_mean.T)
    off_diagonal = symmetric.sum(axis=1) - np.diag(symmetric)
    return off_diagonal / (n_members - 1)


def diverse_weights(
    L: np.ndarray, kl_mean: np.ndarray, beta: float, ridge: float = DIVERSE_RIDGE
) -> tuple[np.ndarray, np.ndarray]:
    """qp-diverse: w = argmin wᵀ(E + lambda I)w - beta kᵀw on the simplex; (w, gradient), (M,).

    E = ``error_cooccurrence(L)`` (wᵀEw = mean_s (sum_i w_i L_i(s))², the squared ensemble error
    of Eq. 2 with beta = 0), k = ``diversity_scores(kl_mean)``: the error term stays squared as in
    the paper, the diversity term is a linear *reward* instead of a squared one. Convex: E is a
    Gram matrix (PSD, see ``error_cooccurrence``), lambda I with lambda > 0 is positive definite,
    so P = E + lambda I is positive definite and the objective strictly convex on the convex
    simplex: one minimiser, which Clarabel finds. The ridge spreads the weight over the members
    (without it, when L = 0 the objective is linear and all weight goes to one vertex).

    The gradient g = 2(E + lambda I)w - beta k is equal (to nu) on the support and >= nu off it;
    it ranks the members the optimum leaves at w = 0 (a smaller g is closer to entering).
    """
    ridge = float(ridge)
    if not np.isfinite(ridge) or ridge <= 0.0:
        raise ValueError(f"the qp-diverse ridge lambda must be finite and > 0; got {ridge}")
    E = error_cooccurrence(L)
    P = E + ridge * np.eye(E.shape[0])
    q = -float(beta) * diversity_scores(kl_mean)
    w = solve_simplex_qp(P, q)
    return w, 2.0 * P @ w + q


@dataclass(frozen=True)
class ErrorTerms:
    """Whether the error term of Eq. 4 is alive: the sizes of L' and its two terms (Eq. 7).

    Medians of absolute values; the per-run ones pool every member's states, the per-member ones
    are NaN (null in JSON) where a learner does not report the term (Q-learners: no pi_loss).
    """

    error_median_abs: float  # median |L'| over members and states (the default T_err)
    pi_loss_median_abs: float  # median |pi_loss| = |-log pi(a|s) A(s, a)|
    v_loss_median_abs: float  # median |V_loss| (the value term before C_v: a TD error)
    error_median_abs_per_member: np.ndarray  # (M,)
    pi_loss_median_abs_per_member: np.ndarray  # (M,)
    v_loss_median_abs_per_member: np.ndarray  # (M,)


def _median_abs(values: Sequence[np.ndarray | None]) -> tuple[float, np.ndarray]:
    per_member = np.array(
        [np.nan if v is None else float(np.median(np.abs(v))) for v in values], dtype=np.float64
    )
    present = [np.abs(np.asarray(v, np.float64)).reshape(-1) for v in values if v is not None]
    pooled = float(np.median(np.concatenate(present))) if present else float("nan")
    return pooled, per_member


def error_terms(evaluations: Sequence[SnapshotEvaluation]) -> ErrorTerms:
    """Medians of |L'|, |pi_loss| and |V_loss|, per run and per member."""
    error, error_each = _median_abs([e.errors for e in evaluations])
    pi_loss, pi_each = _median_abs([e.pi_loss for e in evaluations])
    v_loss, v_each = _median_abs([e.v_loss for e in evaluations])
    return ErrorTerms(error, pi_loss, v_loss, error_each, pi_each, v_each)


def _floats(x: Any) -> Any:
    """JSON has no NaN/Inf: those become null (arrays to nested lists, scalars to float/None)."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 0:
        return float(x) if np.isfinite(x) else None
    # numpy's stubs read where(cond, x, None) as the one-argument form; it is an object array
    return cast(np.ndarray, np.where(np.isfinite(x), x, None)).tolist()


@dataclass
class SelectionResult:
    """The outcome of selection, written to the bundle's selection.json."""

    selector: str
    strategy: str
    m: int
    beta: float
    chosen: list[int]  # selected snapshot indices (cycle - 1), ascending
    weights: np.ndarray  # (M,) bundle weights: w (qp, eval-return), w_diverse (qp-diverse), else
    # 1/m on the chosen
    w: np.ndarray  # (M,) QP solution of Eq. 8 (computed for every selector, for comparison)
    w_diverse: np.ndarray  # (M,) qp-diverse's solution (computed for every selector, likewise)
    B: np.ndarray  # (M, M) Eq. 9
    E: np.ndarray  # (M, M) qp-diverse's error co-occurrence L Lᵀ / |S|
    kl_mean: np.ndarray  # (M, M) KL_ik averaged over the sampled states
    diversity: np.ndarray  # (M,) k_i of qp-diverse: mean symmetric KL to the other members
    ridge: float  # lambda of qp-diverse
    t_err: float
    epsilon: float | None  # Eq. 4 radius on actions rescaled to [-1, 1]; None for discrete
    error_rate: np.ndarray  # (M,) share of states with L_i(s) = 1
    match_rate: np.ndarray  # (M,) share of states where a_i matches a_e
    terms: ErrorTerms  # medians of |L'|, |pi_loss|, |V_loss|
    returns: np.ndarray  # (M,) recent training return per snapshot
    measured: np.ndarray  # (M,) mean measured return per snapshot (NaN where not measured)
    n_states: int
    objective: float  # wᵀBw at the QP solution

    def to_json(self) -> dict[str, Any]:
        chosen_returns = self.returns[self.chosen]
        finite = chosen_returns[np.isfinite(chosen_returns)]
        terms = self.terms
        return {
            "selector": self.selector,
            "strategy": self.strategy,
            "m": self.m,
            "beta": self.beta,
            "chosen": list(self.chosen),
            "weights": _floats(self.weights),
            "w": _floats(self.w),
            "w_diverse": _floats(self.w_diverse),
            "B": _floats(self.B),
            "E": _floats(self.E),
            "kl_mean": _floats(self.kl_mean),
            "diversity": _floats(self.diversity),
            "ridge": self.ridge,
            "t_err": self.t_err,
            "epsilon": self.epsilon,
            # is the error term alive? (Eq. 4 and Eq. 7)
            "error_median_abs": _floats(terms.error_median_abs),
            "pi_loss_median_abs": _floats(terms.pi_loss_median_abs),
            "v_loss_median_abs": _floats(terms.v_loss_median_abs),
            "error_median_abs_per_member": _floats(terms.error_median_abs_per_member),
            "pi_loss_median_abs_per_member": _floats(terms.pi_loss_median_abs_per_member),
            "v_loss_median_abs_per_member": _floats(terms.v_loss_median_abs_per_member),
            "match_rate_overall": float(self.match_rate.mean()),
            "match_rate": _floats(self.match_rate),
            "error_rate": _floats(self.error_rate),
            "returns": _floats(self.returns),
            "measured_returns": _floats(self.measured),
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
    measured: Sequence[float | None] | None = None,
    strategy: str | None = None,
    low: Any = None,
    high: Any = None,
    discrete: bool,
    seed: int = 0,
    t_err: float | None = None,
    epsilon: float | None = None,
    ridge: float = DIVERSE_RIDGE,
) -> SelectionResult:
    """Run the selection of Eq. 2-10 (docs/selection.md) on M snapshots over the same K states.

    Args:
        evaluations: per snapshot, its actions, action distribution and errors L' (and terms).
        returns: per snapshot, its recent training return (None where unknown).
        measured: per snapshot, its mean measured return (greedy episodes; None where unknown),
            what ``eval-return`` ranks.
        m: members to select; beta: diversity weight of Eq. 10 in [0, 10].
        selector: a key of SELECTORS; strategy: the ensemble strategy for a_e (default
            majority_vote for discrete actions, average for continuous ones).
        low, high: action bounds (continuous); discrete: the action space kind.
        seed: seeds the vote tie breaks of a_e and the random selector.
        t_err, epsilon: Eq. 4 overrides (defaults: median |L'|; 0.01 on actions rescaled to
            [-1, 1] per dimension).
        ridge: lambda of qp-diverse (``diverse_weights``).
    """
    n_members = len(evaluations)
    validate(n_members, m, beta, selector)
    if len(returns) != n_members:
        raise ValueError(f"returns has {len(returns)} entries for {n_members} snapshots")
    kind = "discrete" if discrete else "continuous"
    strategy = strategy or fallback_strategy(kind)
    if get_strategy(strategy).kind != kind:
        raise ValueError(
            f"strategy {strategy!r} does not fit a {kind} action space; "
            f"choose from {strategies_for(kind)}"
        )
    radius = None if discrete else check_epsilon(DEFAULT_EPSILON if epsilon is None else epsilon)
    a_e = ensemble_actions(evaluations, strategy=strategy, low=low, high=high, seed=seed)
    actions = np.stack([np.asarray(e.actions) for e in evaluations])
    errors = np.stack([np.asarray(e.errors, dtype=np.float64).reshape(-1) for e in evaluations])
    bounds = {"epsilon": radius, "low": low, "high": high}
    L, threshold = error_indicator(errors, actions, a_e, discrete=discrete, t_err=t_err, **bounds)
    match = matches_ensemble(actions, a_e, discrete=discrete, **bounds)
    kl = pairwise_kl([e.distribution for e in evaluations])  # (M, M, K)
    kl_mean = kl.mean(axis=2)
    B = b_matrix(b_vectors(L, kl, beta))
    w = solve_weights(B)
    w_diverse, gradient = diverse_weights(L, kl_mean, beta, ridge)
    returns_arr = np.array([np.nan if r is None else float(r) for r in returns], dtype=np.float64)
    measured_arr = np.array(
        [np.nan if r is None else float(r) for r in (measured or [None] * n_members)],
        dtype=np.float64,
    )
    if measured_arr.shape != (n_members,):
        raise ValueError(f"measured has {measured_arr.size} entries for {n_members} snapshots")
    chosen = SELECTORS[selector](
        SelectorInput(w, returns_arr, m, seed, w_diverse, gradient, measured_arr)
    )
    if selector in ("qp", "eval-return"):  # weighted_average uses the QP's w over the chosen
        weights = w.copy()
    elif selector == "qp-diverse":
        weights = w_diverse.copy()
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
        w_diverse=w_diverse,
        B=B,
        E=error_cooccurrence(L),
        kl_mean=kl_mean,
        diversity=diversity_scores(kl_mean),
        ridge=float(ridge),
        t_err=threshold,
        epsilon=radius,
        error_rate=L.mean(axis=1),
        match_rate=match.mean(axis=1),
        terms=error_terms(evaluations),
        returns=returns_arr,
        measured=measured_arr,
        n_states=int(errors.shape[1]),
        objective=objective(B, w),
    )
