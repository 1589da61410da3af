"""Rainbow, ACER and ACKTR evaluated over a whole ``Transitions`` in chunks, by a path of their own.

The trainer evaluates these learners through ``trainer.learners.error_terms.evaluate_snapshot`` and each
learner's record's ``error_terms``; the tests compare that path with this one, which builds its
batches itself and calls the same formulas (``trainer.learners.algos.evaluate``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch

from trainer.learners.algos.evaluate import acer_terms, rainbow_terms
from trainer.learners.error_formulas import DEFAULT_CHUNK, normalize_observations, normalize_rewards
from trainer.learners.error_terms import _concat, evaluate_snapshot
from trainer.types import SnapshotEvaluation, Transitions


def _chunks(model, tr: Transitions, norm: Mapping | None, chunk_size: int):
    policy = model.policy
    for start in range(0, len(tr.rewards), chunk_size):
        sl = slice(start, start + chunk_size)
        obs = policy.obs_to_tensor(normalize_observations(tr.obs[sl], norm))[0]
        next_obs = policy.obs_to_tensor(normalize_observations(tr.next_obs[sl], norm))[0]
        actions = torch.as_tensor(np.asarray(tr.actions[sl]).astype(np.int64)).reshape(-1, 1)
        rewards = torch.as_tensor(normalize_rewards(tr.rewards[sl], norm))
        not_done = 1.0 - torch.as_tensor(np.asarray(tr.dones[sl], np.float32))
        yield obs, next_obs, actions.to(policy.device), rewards, not_done


def _evaluate(model, tr: Transitions, norm, chunk_size: int, fn: Callable) -> SnapshotEvaluation:
    if len(tr.rewards) == 0:
        raise ValueError("the run has no sampled transitions to evaluate snapshots on")
    model.policy.set_training_mode(False)
    with torch.no_grad():
        parts = [fn(model, *chunk, model.gamma) for chunk in _chunks(model, tr, norm, chunk_size)]
    return _concat(parts)


def evaluate_rainbow(
    model, transitions: Transitions, normalization: Mapping[str, Any] | None = None
) -> SnapshotEvaluation:
    """Actions, softmax(Q) distribution and TD errors of a Rainbow snapshot (see ``_rainbow``)."""
    return _evaluate(model, transitions, normalization, DEFAULT_CHUNK, rainbow_terms)


def evaluate_acer(
    model, transitions: Transitions, normalization: Mapping[str, Any] | None = None
) -> SnapshotEvaluation:
    """Actions, categorical distribution and critic + policy error of an ACER snapshot."""
    return _evaluate(model, transitions, normalization, DEFAULT_CHUNK, acer_terms)


def evaluate_acktr(
    model, transitions: Transitions, normalization: Mapping[str, Any] | None = None
) -> SnapshotEvaluation:
    """ACKTR is A2C with another optimiser: the A2C formula of Eq. 5-7 (``trainer.learners.error_terms``)."""
    return evaluate_snapshot(model, "a2c", transitions, normalization)


EXTRA_EVALUATORS = {"rainbow": evaluate_rainbow, "acer": evaluate_acer, "acktr": evaluate_acktr}
