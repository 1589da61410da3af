"""Selection inputs (docs/selection.md) of Rainbow and ACER snapshots: deterministic actions,
action distributions and each learner's total error L'_i(s) on the K logged one-step transitions.

Notation as ``trainer.learners.error_terms``: a terminal s' (``done``) has no bootstrap; observations and
rewards are normalised with the snapshot's statistics when training normalised them. Both evaluate
with the snapshot's own networks, noise-free (Rainbow's mean weights), on the batches of
``trainer.learners.error_terms.evaluate_snapshot``: each learner's record (``trainer.learners.algos.learners``) names
its ``*_selection`` here, which calls ``batch_terms`` with its formula. ACKTR is A2C with another
optimiser and uses A2C's formula (``trainer.learners.error_terms.on_policy_terms``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from trainer.types import ActionDistribution, SnapshotEvaluation


def rainbow_terms(model, obs, next_obs, actions, rewards, not_done, gamma) -> SnapshotEvaluation:
    """Rainbow: the one-step double-Q TD error on the distribution means Q = sum_j p_j z_j,
    delta = r + gamma (1 - done) Q_target(s', argmax_a Q(s', a)) - Q(s, a); logits = Q."""
    online, target = model.policy.q_net, model.policy.q_net_target
    q = online.q_values(obs, noise=False)  # (K, n)
    selector = online if model.double else target
    next_a = selector.q_values(next_obs, noise=False).argmax(dim=1, keepdim=True)
    next_q = target.q_values(next_obs, noise=False).gather(1, next_a).squeeze(1)
    td = rewards + gamma * not_done * next_q - q.gather(1, actions).squeeze(1)
    logits = q.cpu().numpy()
    td = td.cpu().numpy()
    return SnapshotEvaluation(
        logits.argmax(axis=1), ActionDistribution("categorical", logits=logits), td, v_loss=td
    )


def acer_terms(model, obs, next_obs, actions, rewards, not_done, gamma) -> SnapshotEvaluation:
    """ACER on one-step data (the logged behaviour probabilities are unknown: rho = 1, so the
    bias-correction term vanishes for c >= 1):
    Q_ret = r + gamma (1 - done) V(s'),  V = sum_a pi Q       (Retrace with k = 1)
    critic = Q_ret - Q(s, a);  policy = -log pi(a|s) (Q_ret - V(s));  L' = critic + policy."""
    logits, q = model.policy(obs)
    next_logits, next_q = model.policy(next_obs)
    values = (logits.softmax(-1) * q).sum(-1)
    q_ret = rewards + gamma * not_done * (next_logits.softmax(-1) * next_q).sum(-1)
    critic = q_ret - q.gather(1, actions).squeeze(1)
    policy = -logits.log_softmax(-1).gather(1, actions).squeeze(1) * (q_ret - values)
    out = logits.cpu().numpy()
    return SnapshotEvaluation(
        out.argmax(axis=1),
        ActionDistribution("categorical", logits=out),
        (critic + policy).cpu().numpy(),
        pi_loss=policy.cpu().numpy(),
        v_loss=critic.cpu().numpy(),
    )


def batch_terms(model, batch, gamma: float, terms: Callable) -> SnapshotEvaluation:
    """``terms`` on a ``trainer.learners.error_terms.TransitionBatch`` (a learner's ``*_selection``)."""
    actions = torch.as_tensor(batch.actions_np.astype(np.int64), device=batch.device).reshape(-1, 1)
    return terms(model, batch.obs, batch.next_obs, actions, batch.rewards, batch.not_done, gamma)


def rainbow_selection(model, batch, gamma: float, seed: int) -> SnapshotEvaluation:
    """Selection's L'_i, actions and distribution of a Rainbow snapshot on a ``TransitionBatch``."""
    return batch_terms(model, batch, gamma, rainbow_terms)


def acer_selection(model, batch, gamma: float, seed: int) -> SnapshotEvaluation:
    """Selection's L'_i, actions and distribution of an ACER snapshot on a ``TransitionBatch``."""
    return batch_terms(model, batch, gamma, acer_terms)
