"""From one stacked forward to the ensemble's answer: member actions, aggregation, agreement.

Shared by the server's ``POST /act`` and the clients' in-process ``--bundle`` mode, so both give
the same actions on the same seeds. Seeds: vote ties are drawn from ``default_rng(seed)`` (the
stream ``seerl.strategies.aggregate_batch(seed=seed)`` uses); a deterministic request without a
seed gives a tie to the smallest tied action, as the ONNX graph does (so both answer alike);
sampled member actions from ``default_rng([seed, SAMPLING_STREAM])`` (fresh randomness without
a seed).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
import torch

from seerl.ensemble import StackedEnsemble
from seerl.policies import HEADS
from seerl.strategies import Strategy, aggregate_checked
from seerl.strategies.agreement import agreement_checked
from seerl.strategies.checks import check_bounds

SAMPLING_STREAM = 1


class MemberOutputs(NamedTuple):
    """One stacked forward as numpy, every field with a leading member axis (m, N, ...)."""

    action: np.ndarray  # (m, N) int64 or (m, N, *action_shape) float32
    logits: np.ndarray | None  # (m, N, n): categorical logits or Q-values
    mean: np.ndarray | None  # (m, N, d): Gaussian mean (pre-squash for SAC)
    log_std: np.ndarray | None  # (m, N, d)

    def rows(self, start: int, stop: int) -> MemberOutputs:
        """Observations start..stop of every field (a micro-batch split back per request)."""
        return MemberOutputs(
            self.action[:, start:stop], *(None if f is None else f[:, start:stop] for f in self[1:])
        )


class Combined(NamedTuple):
    actions: np.ndarray  # (N,) int64 or (N, *action_shape) float32
    agreement: np.ndarray  # (N,) in [0, 1]
    member_actions: np.ndarray  # (m, N, ...) the members' actions that were combined


def member_outputs(ensemble: StackedEnsemble, obs: np.ndarray) -> MemberOutputs:
    """obs (N, *obs_shape), already validated -> every member's outputs. Thread-safe."""
    if not obs.flags.writeable:
        obs = obs.copy()  # torch refuses to share read-only buffers (e.g. msgpack frombuffer)
    with torch.inference_mode():
        out = ensemble(torch.from_numpy(obs))

    def numpy(t: torch.Tensor | None) -> np.ndarray | None:
        return None if t is None else t.numpy()

    return MemberOutputs(out.action.numpy(), numpy(out.logits), numpy(out.mean), numpy(out.log_std))


def softmax(logits: np.ndarray) -> np.ndarray:
    z = logits.astype(np.float64)
    z = np.exp(z - z.max(axis=-1, keepdims=True))
    return z / z.sum(axis=-1, keepdims=True)


def sample_members(
    out: MemberOutputs,
    *,
    head: str | Sequence[str],
    low: np.ndarray | None,
    high: np.ndarray | None,
    action_shape: tuple[int, ...],
    rng: np.random.Generator,
) -> np.ndarray:
    """Each member's action sampled from its distribution: (m, N) or (m, N, *action_shape).

    ``head``: the members' head type, or one per member (a mixed bundle; the ensemble's
    ``heads``). Categorical (softmax of logits, or of Q for Q-learners); a Gaussian of the head's
    mean and std, tanh-squashed and rescaled for SAC, clipped to the bounds otherwise
    (deterministic actors use their exploration sigma in the tanh space, clipped to [-1, 1],
    then rescaled). One draw covers every member, so the per-member heads only change how
    each member's draw becomes an action.
    """
    m = out.action.shape[0]
    heads = (head,) * m if isinstance(head, str) else tuple(head)
    if len(heads) != m:
        raise ValueError(f"{len(heads)} head types for {m} members; give one each")
    if out.logits is not None and all(HEADS[h].discrete for h in heads):
        cdf = np.cumsum(softmax(out.logits), axis=-1)  # (m, N, n)
        u = rng.random((*cdf.shape[:-1], 1)) * cdf[..., -1:]
        return np.minimum((cdf < u).sum(axis=-1), cdf.shape[-1] - 1).astype(np.int64)
    assert out.mean is not None and out.log_std is not None and low is not None and high is not None
    mean, std = out.mean.astype(np.float64), np.exp(out.log_std.astype(np.float64))
    u = mean + std * rng.standard_normal(mean.shape)  # (m, N, d)
    lo, hi = low.reshape(-1), high.reshape(-1)
    action = np.empty_like(u)
    for kind in dict.fromkeys(heads):  # each head type turns its members' draws into actions
        to_env = HEADS[kind].sample_to_env
        assert to_env is not None  # box heads only here (check_compatible)
        rows = [k for k, h in enumerate(heads) if h == kind]
        action[rows] = to_env(u[rows], lo, hi)
    n = mean.shape[1]
    return action.astype(np.float32).reshape(m, n, *action_shape)


def combine(
    out: MemberOutputs,
    *,
    kind: str,
    head: str | Sequence[str],
    action_shape: tuple[int, ...],
    rows: np.ndarray,
    strategy: Strategy,
    params: Mapping[str, Any],
    weights: np.ndarray | None,
    low: np.ndarray | None = None,
    high: np.ndarray | None = None,
    deterministic: bool = True,
    seed: int | None = None,
    checked_bounds: tuple[np.ndarray, np.ndarray] | None = None,
    row_seeds: Sequence[int] | None = None,
) -> Combined:
    """Aggregate the members ``rows`` of one forward with ``strategy``.

    ``strategy`` is the record a request resolved to and ``params`` its parameters as
    ``strategy.resolve_params`` returned them (``seerl.served.ServedEnsemble.resolve`` does
    both, once per request): neither is looked up or checked again here. ``head``: the head
    type of every member of the forward, or one per member (the ensemble's ``heads``; only
    sampled actions need it). ``weights`` are the selection weights of those rows as
    ``seerl.strategies.checks.check_weights`` returns them ((m,) float64 >= 0, or None), checked
    once by the caller (``ServedEnsemble`` at load).
    ``checked_bounds``: ``check_bounds(low, high, action_shape)`` computed once by a caller that
    combines often (the server, per bundle). ``row_seeds`` (deterministic only): one seed per
    observation instead of ``seed``, row n answering exactly as a one-row call with seed
    ``row_seeds[n]`` (the episode evaluator batches paired episodes with it).

    The member outputs come from this package's own forward, so their shapes and dtypes are known;
    only what can vary per call is checked (bounds, finite actions), once, and the
    strategy and agreement kernels then run without re-checking (``aggregate_checked``). The
    result is the one ``aggregate_batch``/``agreement_batch`` give (tested).
    """
    per_row = None if row_seeds is None else tuple(int(r) for r in row_seeds)
    if per_row is not None and not deterministic:
        raise ValueError("row_seeds applies to deterministic actions only")
    # a deterministic answer without a seed breaks a vote's tie to the smallest tied action (as
    # the ONNX graph does); with a seed, or per-row seeds, ties are drawn from it
    smallest_tie = deterministic and seed is None and per_row is None
    if deterministic:
        member_actions = out.action[rows]
        tie_seed: int | None = seed
    else:
        stream = None if seed is None else [seed, SAMPLING_STREAM]
        sampled = sample_members(
            out,
            head=head,
            low=low,
            high=high,
            action_shape=action_shape,
            rng=np.random.default_rng(stream),
        )
        member_actions, tie_seed = sampled[rows], seed
    checked_weights = weights
    if kind == "discrete":
        probs = None
        if strategy.needs_probs:
            assert out.logits is not None
            probs = softmax(out.logits[rows])
        actions = aggregate_checked(
            strategy,
            member_actions,
            probs=probs,
            weights=checked_weights,
            params=params,
            seed=tie_seed,
            row_seeds=per_row,
            smallest_tie=smallest_tie,
        )
        return Combined(actions, agreement_checked(kind, member_actions, actions), member_actions)
    if not np.isfinite(member_actions).all():
        raise ValueError("the members produced non-finite actions (NaN or inf)")
    low_flat, high_flat = checked_bounds or check_bounds(low, high, action_shape)
    actions = aggregate_checked(
        strategy,
        member_actions,
        low=low_flat,
        high=high_flat,
        weights=checked_weights,
        params=params,
        seed=tie_seed,
        row_seeds=per_row,
    )
    agreement = agreement_checked(kind, member_actions, actions, low=low_flat, high=high_flat)
    return Combined(actions, agreement, member_actions)
