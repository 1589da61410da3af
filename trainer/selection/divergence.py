"""KL divergences between members' action distributions (the KL term of Eq. 3/10; docs/selection.md).

Categorical (from logits; for Q-learners the logits are the Q-values, i.e. a softmax of Q) and
diagonal Gaussian in closed form. For SAC the Gaussian is the pre-tanh one: tanh is a bijection, and
KL is invariant under a bijective change of variables, so KL(tanh_* p || tanh_* q) = KL(p || q).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from trainer.types import ActionDistribution


def log_softmax(logits: np.ndarray) -> np.ndarray:
    """log softmax over the last axis, shifted by the max so exp never overflows."""
    shifted = logits - logits.max(axis=-1, keepdims=True)  # stable: exp never overflows
    return shifted - np.log(np.exp(shifted).sum(axis=-1, keepdims=True))


def kl_categorical(logits_p: np.ndarray, logits_q: np.ndarray) -> np.ndarray:
    """KL(p || q) of categoricals given by logits (..., n) -> (...); exactly 0 when p == q."""
    log_p = log_softmax(np.asarray(logits_p, dtype=np.float64))
    log_q = log_softmax(np.asarray(logits_q, dtype=np.float64))
    kl = (np.exp(log_p) * (log_p - log_q)).sum(axis=-1)
    return np.maximum(kl, 0.0)  # rounding can leave -1e-17


def kl_diag_gaussian(
    mean_p: np.ndarray, log_std_p: np.ndarray, mean_q: np.ndarray, log_std_q: np.ndarray
) -> np.ndarray:
    """KL(p || q) of diagonal Gaussians (..., d) -> (...), closed form summed over d.

    KL = sum_d [log s_q - log s_p + (s_p^2 + (mu_p - mu_q)^2) / (2 s_q^2) - 1/2].
    """
    mean_p, mean_q = np.asarray(mean_p, np.float64), np.asarray(mean_q, np.float64)
    log_std_p, log_std_q = np.asarray(log_std_p, np.float64), np.asarray(log_std_q, np.float64)
    log_ratio = log_std_q - log_std_p
    per_dim = (
        log_ratio
        + 0.5 * np.exp(-2.0 * log_ratio)
        + 0.5 * (mean_p - mean_q) ** 2 * np.exp(-2.0 * log_std_q)
        - 0.5
    )
    return np.maximum(per_dim.sum(axis=-1), 0.0)


def _gaussian_params(d: ActionDistribution) -> tuple[np.ndarray, np.ndarray]:
    """(mean, log_std) flattened to (K, d); a log_std without the state axis is broadcast."""
    mean = np.asarray(d.mean, dtype=np.float64)
    log_std = np.broadcast_to(np.asarray(d.log_std, dtype=np.float64), mean.shape)
    return mean.reshape(mean.shape[0], -1), log_std.reshape(mean.shape[0], -1)


def pairwise_kl(distributions: Sequence[ActionDistribution]) -> np.ndarray:
    """KL_ik(s) = KL(pi_i(s) || pi_k(s)) for every pair of members: (M, M, K), zero diagonal."""
    if not distributions:
        raise ValueError("pairwise_kl needs at least one member distribution")
    kinds = {d.kind for d in distributions}
    if len(kinds) != 1:
        raise ValueError(f"members have different distribution kinds {sorted(kinds)}")
    kind = kinds.pop()
    n_members = len(distributions)
    if kind == "categorical":
        logits = np.stack([np.asarray(d.logits, np.float64) for d in distributions])  # (M, K, n)
        kl = np.stack([kl_categorical(logits[i][None], logits) for i in range(n_members)])
    elif kind == "gaussian":
        params = [_gaussian_params(d) for d in distributions]
        mean = np.stack([p[0] for p in params])  # (M, K, d)
        log_std = np.stack([p[1] for p in params])
        kl = np.stack(
            [
                kl_diag_gaussian(mean[i][None], log_std[i][None], mean, log_std)
                for i in range(n_members)
            ]
        )
    else:
        raise ValueError(f"unknown distribution kind {kind!r}; expected categorical or gaussian")
    kl[np.arange(n_members), np.arange(n_members)] = 0.0  # KL(p || p) = 0 exactly
    return kl
