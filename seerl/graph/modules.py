"""Torch modules equivalent to the served ensemble, written for ``torch.onnx``.

:class:`EnsembleGraph` is the whole answer of ``POST /act`` for a fixed strategy and member set:
observation normalisation and the fused forward of the members (the core's
:class:`~seerl.ensemble.StackedEnsemble` itself), the strategy (a tensor kernel of
``seerl.graph.strategies``), clipping to the action bounds and the agreement.
:class:`MemberGraph` is the fused forward alone, every member's outputs, for a server whose
strategies stay per request (``seerl serve --backend onnx``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from seerl.ensemble import StackedEnsemble
from seerl.graph.strategies import (
    GraphContext,
    agreement,
    box_diagonal,
    graph_kernel,
    with_probs,
)
from seerl.policies import PolicyOutput
from seerl.strategies import STRATEGIES

# The graph's inputs and outputs, by name (docs/export.md).
OBSERVATION = "observation"
ACTION, AGREEMENT, MEMBER_ACTIONS = "action", "agreement", "member_actions"
ENSEMBLE_OUTPUTS = (ACTION, AGREEMENT, MEMBER_ACTIONS)
MEMBER_OUTPUTS = PolicyOutput._fields  # action, logits, mean, log_std


def _softmax64(logits: Tensor) -> Tensor:
    """seerl.combine.softmax: float64, shifted by the max."""
    z = logits.to(torch.float64)
    z = torch.exp(z - z.amax(dim=-1, keepdim=True))
    return z / z.sum(dim=-1, keepdim=True)


class EnsembleGraph(nn.Module):
    """observation (N, *obs_shape) -> action, agreement (N,) float64, member_actions (m, N, ...).

    ``ensemble`` holds exactly the members to combine (``StackedEnsemble.subset``), ``weights``
    their selection weights, ``params`` the strategy's resolved parameters. Deterministic: each
    member's greedy action, as ``POST /act`` with ``deterministic: true``.
    """

    def __init__(
        self,
        ensemble: StackedEnsemble,
        *,
        kind: str,
        strategy: str,
        weights: np.ndarray,
        params: Mapping[str, Any],
        low: np.ndarray | None = None,
        high: np.ndarray | None = None,
    ) -> None:
        super().__init__()
        self.ensemble = ensemble
        self.kind = kind
        self.kernel = graph_kernel(strategy)
        self.needs_probs = STRATEGIES[strategy].needs_probs
        self.action_shape = tuple(ensemble.action_space.shape)
        self.size = int(np.prod(self.action_shape)) if self.action_shape else 1
        as64 = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float64).reshape(-1))  # noqa: E731
        self.low = None if low is None else as64(low)
        self.high = None if high is None else as64(high)
        self.ctx = GraphContext.build(
            low=self.low if self.low is not None else torch.zeros(0, dtype=torch.float64),
            high=self.high if self.high is not None else torch.zeros(0, dtype=torch.float64),
            weights=as64(weights),
            params=dict(params),
        )
        self.diagonal = None if low is None else box_diagonal(self.ctx.low, self.ctx.high)

    def forward(self, obs: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        out = self.ensemble(obs)
        members = out.action  # (m, N) int64 or (m, N, *action_shape) float32
        if self.kind == "discrete":
            ctx = self.ctx
            if self.needs_probs:
                assert out.logits is not None  # discrete heads compute logits or Q-values
                ctx = with_probs(ctx, _softmax64(out.logits))
            action = self.kernel(members, ctx)
            return action, agreement("discrete", members, action, None, None), members
        m = members.shape[0]
        flat = members.to(torch.float64).reshape(m, -1, self.size)  # (m, N, D)
        assert self.low is not None and self.high is not None  # a box has bounds
        result = torch.minimum(torch.maximum(self.kernel(flat, self.ctx), self.low), self.high)
        action = result.to(torch.float32)  # the server answers float32 too
        score = agreement(
            "continuous", flat, action.to(torch.float64), self.low, self.high, self.diagonal
        )
        return action.reshape(-1, *self.action_shape), score, members


class MemberGraph(nn.Module):
    """observation (N, *obs_shape) -> the members' outputs, the fields of ``PolicyOutput`` that
    every member computes (``fields``), each with a leading member axis (m, N, ...)."""

    def __init__(self, ensemble: StackedEnsemble, example: Tensor) -> None:
        super().__init__()
        self.ensemble = ensemble
        with torch.no_grad():
            out = ensemble(example)
        self.fields = tuple(f for f, v in zip(MEMBER_OUTPUTS, out, strict=True) if v is not None)

    def forward(self, obs: Tensor) -> tuple[Tensor, ...]:
        out = self.ensemble(obs)._asdict()
        return tuple(out[f] for f in self.fields)
