"""Convex quadratic programs on the probability simplex (the solver of Eq. 8 and of qp-diverse).

    minimise  wᵀPw + qᵀw   subject to  sum(w) = 1,  w >= 0,      P symmetric PSD, (M,)

Pure math (numpy, scipy, clarabel): Clarabel's interior point finds the optimum; an active-set
polish on its support makes it exact (also for a singular P: few states, identical snapshots);
the better of the feasible candidates is returned. Both callers' matrices are PSD by construction
(Gram matrices, plus a ridge), so the problem is convex and the KKT point is a global optimum.
"""

from __future__ import annotations

import clarabel
import numpy as np
from scipy import sparse


def objective(P: np.ndarray, w: np.ndarray, q: np.ndarray | None = None) -> float:
    """wᵀPw (+ qᵀw)."""
    value = float(w @ P @ w)
    return value if q is None else value + float(q @ w)


def _to_simplex(w: np.ndarray) -> np.ndarray | None:
    """Clip a solver's tiny negatives and renormalise; None when nothing usable is left."""
    w = np.where(np.isfinite(w), np.maximum(w, 0.0), 0.0)
    total = w.sum()
    return w / total if total > 0 else None


def _clarabel(P: np.ndarray, q: np.ndarray) -> np.ndarray | None:
    """min 1/2 wᵀ(2P)w + qᵀw  s.t.  1ᵀw = 1 (zero cone), w >= 0 (nonnegative cone)."""
    n = P.shape[0]
    P2 = sparse.csc_matrix(np.triu(2.0 * P))
    A = sparse.csc_matrix(np.vstack([np.ones((1, n)), -np.eye(n)]))
    b = np.concatenate([[1.0], np.zeros(n)])
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-10
    cones = [clarabel.ZeroConeT(1), clarabel.NonnegativeConeT(n)]
    solution = clarabel.DefaultSolver(P2, np.asarray(q, np.float64), A, b, cones, settings).solve()
    ok = str(solution.status) in ("Solved", "AlmostSolved", "SolverStatus.Solved")
    return _to_simplex(np.asarray(solution.x, dtype=np.float64)) if ok else None


def _kkt_on_support(P: np.ndarray, q: np.ndarray, support: np.ndarray) -> tuple[np.ndarray, float]:
    """min wᵀPw + qᵀw s.t. 1ᵀw = 1 on the coordinates in `support` (others 0), via lstsq.

    Stationarity 2 P_SS w_S + q_S = nu 1 with 1ᵀ w_S = 1. lstsq also handles a singular P_SS: the
    system is consistent when the objective is bounded below on the face, and it returns a
    minimiser.
    """
    idx = np.flatnonzero(support)
    k = idx.size
    kkt = np.zeros((k + 1, k + 1))
    kkt[:k, :k] = 2.0 * P[np.ix_(idx, idx)]
    kkt[:k, k] = -1.0
    kkt[k, :k] = 1.0
    rhs = np.zeros(k + 1)
    rhs[:k] = -q[idx]
    rhs[k] = 1.0
    solution = np.linalg.lstsq(kkt, rhs, rcond=None)[0]
    w = np.zeros(P.shape[0])
    w[idx] = solution[:k]
    return w, float(solution[k])


def _polish(
    P: np.ndarray, q: np.ndarray, start: np.ndarray, tol: float = 1e-9
) -> np.ndarray | None:
    """Active-set refinement from a solver's support to a KKT point (machine precision).

    KKT on the simplex: g = 2Pw + q equals nu on the support and g_j >= nu off it, w >= 0.
    """
    n = P.shape[0]
    support = start > tol * start.max()
    for _ in range(2 * n + 2):
        w, nu = _kkt_on_support(P, q, support)
        if w[support].min() < -tol:  # infeasible: drop the most negative coordinate
            support[np.argmin(np.where(support, w, np.inf))] = False
            continue
        projected = _to_simplex(w)
        if projected is None:
            return None
        w = projected
        gap = 2.0 * P @ w + q - nu  # >= 0 off the support at an optimum
        gap[support] = np.inf
        if gap.min() >= -tol * max(1.0, abs(nu)):
            return w
        support[np.argmin(gap)] = True  # the most violated coordinate enters
    return None


def solve_simplex_qp(P: np.ndarray, q: np.ndarray | None = None) -> np.ndarray:
    """w = argmin wᵀPw + qᵀw subject to sum(w) = 1, w >= 0; (M,) feasible, never NaN.

    Args:
        P: (M, M) symmetric positive semidefinite (symmetrised here; not checked for PSD).
        q: (M,) linear term; default zero.

    Uniform weights when P and q are zero (every point is optimal).
    """
    P = np.asarray(P, dtype=np.float64)
    if P.ndim != 2 or P.shape[0] != P.shape[1] or P.shape[0] == 0:
        raise ValueError(f"the QP matrix must be a non-empty square (M, M); got shape {P.shape}")
    n = P.shape[0]
    q = np.zeros(n) if q is None else np.asarray(q, dtype=np.float64).reshape(-1)
    if q.shape != (n,):
        raise ValueError(f"the QP's linear term must have shape ({n},); got {q.shape}")
    if not (np.isfinite(P).all() and np.isfinite(q).all()):
        raise ValueError("the QP matrix or its linear term contains NaN or Inf")
    uniform = np.full(n, 1.0 / n)
    scale = max(np.abs(P).max(), np.abs(q).max())
    if n == 1 or scale == 0.0:
        return uniform
    Ps, qs = 0.5 * (P + P.T) / scale, q / scale  # scaling changes the objective, not the minimiser
    solver_w = _clarabel(Ps, qs)
    polished = _polish(Ps, qs, solver_w if solver_w is not None else uniform)
    candidates = [w for w in (polished, solver_w, uniform) if w is not None]
    return candidates[int(np.argmin([objective(Ps, w, qs) for w in candidates]))]


def solve_weights(B: np.ndarray) -> np.ndarray:
    """Eq. 8: w = argmin wᵀBw subject to sum(w) = 1, w >= 0; (M,) feasible, never NaN.

    Uniform weights when B is zero.
    """
    B = np.asarray(B, dtype=np.float64)
    if B.ndim != 2 or B.shape[0] != B.shape[1] or B.shape[0] == 0:
        raise ValueError(f"B must be a non-empty square (M, M) matrix; got shape {B.shape}")
    if not np.isfinite(B).all():
        raise ValueError("B contains NaN or Inf")
    return solve_simplex_qp(B)
