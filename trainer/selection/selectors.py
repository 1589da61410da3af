"""The selectors (RQ3): which m of the M snapshots become the members, from the QP's weights,
qp-diverse's, the training or measured returns; ``trainer.selection.objective`` solves what they read.
Ties go to the later snapshot (:func:`top_m`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

# Weights within this distance of each other are tied (top_m hands the tie to the later snapshot).
WEIGHT_TIE_ATOL = 1e-9


def top_m(w: np.ndarray, m: int, gradient: np.ndarray | None = None) -> list[int]:
    """Indices of the m largest weights, ascending; weights tied within 1e-9 go to the later one.

    ``gradient`` (optional, (M,)): among tied weights (e.g. the members a QP left at 0), the
    smaller gradient of the QP's objective ranks first (ties within 1e-9 of its scale), then the
    later snapshot.
    """
    w = np.asarray(w, dtype=np.float64)
    g = None if gradient is None else np.asarray(gradient, dtype=np.float64)
    g_atol = 0.0 if g is None else WEIGHT_TIE_ATOL * max(1.0, float(np.abs(g).max()))
    left = list(range(w.size))
    chosen: list[int] = []
    for _ in range(m):
        best = max(w[i] for i in left)
        tied = [i for i in left if w[i] >= best - WEIGHT_TIE_ATOL]
        if g is not None:
            least = min(g[i] for i in tied)
            tied = [i for i in tied if g[i] <= least + g_atol]
        pick = max(tied)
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
    w_diverse: np.ndarray  # (M,) qp-diverse's weights (``diverse_weights``)
    gradient_diverse: np.ndarray  # (M,) its objective's gradient at w_diverse (ranks w = 0 ties)
    measured: np.ndarray  # (M,) mean measured (greedy episode) return per snapshot, NaN unknown


def _select_qp(x: SelectorInput) -> list[int]:
    return top_m(x.w, x.m)


def _select_qp_diverse(x: SelectorInput) -> list[int]:
    return top_m(x.w_diverse, x.m, gradient=x.gradient_diverse)


def _select_top_return(x: SelectorInput) -> list[int]:
    return top_m(np.nan_to_num(x.returns, nan=-np.inf), x.m)  # unknown return ranks last


def _select_eval_return(x: SelectorInput) -> list[int]:
    if np.isnan(x.measured).all():
        raise ValueError(
            "selector 'eval-return' needs the snapshots' measured returns; none has one "
            "(train with --eval-episodes N > 0, or choose another --selector)"
        )
    return top_m(np.nan_to_num(x.measured, nan=-np.inf), x.m)  # ties to the later snapshot


def _select_last_m(x: SelectorInput) -> list[int]:
    return list(range(x.w.size - x.m, x.w.size))


def _select_all(x: SelectorInput) -> list[int]:
    return list(range(x.w.size))


def _select_random(x: SelectorInput) -> list[int]:
    rng = np.random.default_rng(x.seed)
    return sorted(int(i) for i in rng.choice(x.w.size, size=x.m, replace=False))


SELECTORS: dict[str, Callable[[SelectorInput], list[int]]] = {
    "eval-return": _select_eval_return,
    "qp": _select_qp,
    "qp-diverse": _select_qp_diverse,
    "top-return": _select_top_return,
    "last-m": _select_last_m,
    "all": _select_all,
    "random": _select_random,
}
