"""One snapshot's selection inputs over all K logged transitions: ``evaluate_snapshot`` runs the
formula its learner's record names (``trainer.learners.error_formulas`` for SB3's learners,
``trainer.learners.algos.evaluate`` for the project's own) in chunks, with the snapshot's own networks.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm

from trainer.learners.error_formulas import (
    DEFAULT_CHUNK,
    TransitionBatch,
    normalize_observations,
    normalize_rewards,
)
from trainer.learners.registry import get_algo
from trainer.types import ActionDistribution, SnapshotEvaluation, Transitions

# the formulas' helpers, read here by the callers of evaluate_snapshot
__all__ = ["evaluate_snapshot", "normalize_observations", "normalize_rewards"]


def _concat(parts: list[SnapshotEvaluation]) -> SnapshotEvaluation:
    def cat(values: list[np.ndarray | None]) -> np.ndarray | None:
        present = [v for v in values if v is not None]
        return None if len(present) < len(values) else np.concatenate(present)

    dists = [p.distribution for p in parts]
    distribution = ActionDistribution(
        dists[0].kind,
        logits=cat([d.logits for d in dists]),
        mean=cat([d.mean for d in dists]),
        log_std=cat([d.log_std for d in dists]),
    )

    def term(values: list[np.ndarray | None]) -> np.ndarray | None:
        present = [v for v in values if v is not None]
        return None if len(present) < len(values) else np.concatenate(present).astype(np.float64)

    return SnapshotEvaluation(
        np.concatenate([p.actions for p in parts]),
        distribution,
        np.concatenate([p.errors for p in parts]).astype(np.float64),
        term([p.pi_loss for p in parts]),
        term([p.v_loss for p in parts]),
    )


def evaluate_snapshot(
    model: BaseAlgorithm,
    algo: str,
    transitions: Transitions,
    normalization: Mapping[str, Any] | None = None,
    *,
    gamma: float | None = None,
    chunk_size: int = DEFAULT_CHUNK,
    seed: int = 0,
) -> SnapshotEvaluation:
    """Actions a_i(s), distribution pi_i(s) and total error L'_i(s) of one snapshot on K states.

    Args:
        model: the snapshot's SB3 model (its own networks are used throughout).
        algo: a key of ``trainer.learners.registry.LEARNERS``; its record's ``error_terms`` is the formula.
        transitions: the run's K logged transitions, raw observations.
        normalization: the snapshot's VecNormalize statistics {"mean", "var", "clip_obs",
            "epsilon"}, or None when training did not normalise observations.
        gamma: discount; default the model's own.
        chunk_size: transitions per batched forward pass.
        seed: seeds SAC's sampled actions (chunk c uses seed + c).
    """
    learner = get_algo(algo)
    if not isinstance(model, learner.cls):  # the formula reads that class's networks
        raise ValueError(
            f"selection has no error formula for a {type(model).__name__} model as "
            f"{learner.name!r}; {learner.name!r} evaluates {learner.cls.__name__} models"
        )
    evaluator = learner.error_terms
    n_states = len(transitions.rewards)
    if n_states == 0:
        raise ValueError("the run has no sampled transitions to evaluate snapshots on")
    discount = float(model.gamma if gamma is None else gamma)
    model.policy.set_training_mode(False)
    parts = []
    with torch.no_grad():
        for c, start in enumerate(range(0, n_states, chunk_size)):
            chunk = TransitionBatch(
                model, transitions, slice(start, start + chunk_size), normalization
            )
            parts.append(evaluator(model, chunk, discount, seed + c))
    return _concat(parts)
