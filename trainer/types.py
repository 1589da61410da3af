"""Types shared by the learners and policy selection."""

from __future__ import annotations

from typing import Literal, NamedTuple

import numpy as np


class Transitions(NamedTuple):
    """K logged transitions (s, a, r, s', done); raw (unnormalised) observations."""

    obs: np.ndarray  # (K, *obs_shape)
    actions: np.ndarray  # (K,) int for discrete, (K, *action_shape) float in env units
    rewards: np.ndarray  # (K,)
    next_obs: np.ndarray  # (K, *obs_shape)
    dones: np.ndarray  # (K,) 1.0 where s' is terminal (not merely truncated)


class ActionDistribution(NamedTuple):
    """A member's action distribution on K states, as needed for the KL of Eq. 8.

    ``categorical``: ``logits`` (K, n) (for Q-learners: Q-values, the softmax of Q is the
    distribution). ``gaussian``: diagonal Gaussian ``mean``/``log_std`` (K, d); for SAC the
    pre-tanh parameters (the KL is invariant under the tanh squash); for deterministic actors the
    actor output with the exploration sigma.
    """

    kind: Literal["categorical", "gaussian"]
    logits: np.ndarray | None = None
    mean: np.ndarray | None = None
    log_std: np.ndarray | None = None


class SnapshotEvaluation(NamedTuple):
    """What selection needs of one snapshot on the sampled transitions.

    ``pi_loss`` and ``v_loss`` are the two terms of Eq. 7 (L' = pi_loss + C_v * V_loss), kept so
    the selection result can show whether each is alive; ``v_loss`` alone for Q-learners (their
    L' is the TD error), None where a learner does not split its error.
    """

    actions: np.ndarray  # deterministic actions a_i(s): (K,) int or (K, *action_shape) env units
    distribution: ActionDistribution
    errors: np.ndarray  # (K,) the learner's total error L'_i(s) on each logged transition
    pi_loss: np.ndarray | None = None  # (K,) -log pi(a|s) * A(s, a) of Eq. 6
    v_loss: np.ndarray | None = None  # (K,) the value term of Eq. 7 (a TD error), before C_v
