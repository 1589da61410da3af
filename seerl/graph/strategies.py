"""The strategies as tensor programs: torch versions of ``seerl.strategies.kernels`` for a graph.

Each kernel here computes what its numpy twin computes (``tests/graph/test_tensor_strategies.py``
checks every one against ``aggregate_batch`` on random inputs), written with operations that
``torch.onnx`` turns into plain ONNX operators: no Python branch on a tensor's value, and loops
only over sizes fixed at export (the member count m, the action size D). Continuous kernels
compute in float64, as the numpy kernels do.

One rule differs, and only where the numpy kernel draws a random number: a tie of the discrete
votes. ``majority_vote`` and ``soft_vote`` break ties uniformly at random from the request seed on
the server; a graph has no seed, so here a tie goes to the smallest tied action index. With no
tie both give the same action (the numpy kernel's draw then picks the only candidate).

A strategy whose math is not a tensor program has no kernel here; :func:`graph_kernel` refuses it
with the reason recorded in :data:`NOT_TENSOR_PROGRAMS`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any

import torch
from torch import Tensor

from seerl.strategies import STRATEGIES

# Ties of float scores, as in seerl.strategies.kernels: relative tolerance 1e-9.
_TIE_RTOL = 1e-9
TIE_RULE = "a tie of the vote goes to the smallest tied action index"


@dataclass(frozen=True)
class GraphContext:
    """What a graph kernel may use besides the member actions; fixed when the graph is built."""

    low: Tensor  # (D,) float64, -inf where unbounded; empty for discrete actions
    high: Tensor  # (D,) float64, +inf where unbounded
    weights: Tensor  # (m,) float64 >= 0, the members' selection weights
    params: Mapping[str, Any]  # the strategy's defaults updated with the export's params
    probs: Tensor | None = None  # (m, N, n_actions) float64, discrete strategies only

    # settled when the graph is built (:meth:`build`): a traced graph cannot branch on a value
    weights_sum_to_zero: bool = False

    @classmethod
    def build(
        cls, low: Tensor, high: Tensor, weights: Tensor, params: Mapping[str, Any]
    ) -> GraphContext:
        return cls(low, high, weights, params, None, not bool((weights != 0).any()))


GraphKernel = Callable[[Tensor, GraphContext], Tensor]


def with_probs(ctx: GraphContext, probs: Tensor) -> GraphContext:
    """``ctx`` with the members' action probabilities (computed in the graph, per batch)."""
    return replace(ctx, probs=probs)


def _member_mean(actions: Tensor, w: Tensor) -> Tensor:
    """Weighted mean over members of (m, N, D) actions; w broadcasts to them, zero = left out.

    Taken about the smallest included member, as the numpy kernel does, so all-equal members
    give back their action exactly.
    """
    w = w.expand_as(actions)
    included = w > 0
    inf = torch.full_like(actions, float("inf"))
    ref = torch.where(included, actions, inf).amin(dim=0)  # (N, D)
    dev = torch.where(included, actions - ref, torch.zeros_like(actions))
    return ref + (w * dev).sum(dim=0) / w.sum(dim=0)


def _is_tie(scores: Tensor, best: Tensor) -> Tensor:
    """np.isclose(scores, best, rtol=1e-9, atol=0)."""
    return (scores - best).abs() <= _TIE_RTOL * best.abs()


# --------------------------------------------------------------------------- discrete


def majority_vote(actions: Tensor, ctx: GraphContext) -> Tensor:
    """Eq. 11: the most frequent member action; a tie goes to the smallest tied action."""
    votes = (actions.unsqueeze(0) == actions.unsqueeze(1)).sum(dim=1)  # (m, N)
    top = votes == votes.amax(dim=0, keepdim=True)
    sentinel = torch.full_like(actions, torch.iinfo(torch.int64).max)
    return torch.where(top, actions, sentinel).amin(dim=0)


def soft_vote(actions: Tensor, ctx: GraphContext) -> Tensor:
    """Argmax of the members' mean action probabilities; a tie goes to the smallest action."""
    assert ctx.probs is not None  # EnsembleGraph passes probs to strategies that need them
    mean_probs = ctx.probs.sum(dim=0) / ctx.probs.shape[0]  # (N, n_actions)
    tied = _is_tie(mean_probs, mean_probs.amax(dim=-1, keepdim=True))
    return torch.argmax(tied.to(torch.int32), dim=-1)  # the first tied index


# --------------------------------------------------------------------------- continuous


def average(actions: Tensor, ctx: GraphContext) -> Tensor:
    return _member_mean(actions, torch.ones_like(actions))


def binning(actions: Tensor, ctx: GraphContext) -> Tensor:
    """Per dimension, the mean of the members in the most populated of ``bins`` equal bins."""
    bins = float(min(ctx.params["bins"], 2**53))
    lo = torch.where(torch.isfinite(ctx.low), ctx.low, actions.amin(dim=0))  # (N, D)
    hi = torch.where(torch.isfinite(ctx.high), ctx.high, actions.amax(dim=0))
    span = hi - lo
    pos = torch.floor((actions - lo) / span * bins)  # (m, N, D); inf/nan where span <= 0
    idx = torch.where(span > 0, pos, torch.zeros_like(pos)).clamp(0.0, bins - 1.0)
    counts = (idx.unsqueeze(0) == idx.unsqueeze(1)).sum(dim=1)  # (m, N, D): bin-mates
    in_top = counts == counts.amax(dim=0, keepdim=True)
    return _member_mean(actions, in_top.to(actions.dtype))


def density(actions: Tensor, ctx: GraphContext) -> Tensor:
    """DBS, Eq. 12: the member of highest density; ties to the larger weight, then the later one."""
    h = float(ctx.params["h"])
    m = actions.shape[0]
    diff = actions.unsqueeze(0) - actions.unsqueeze(1)  # (m, m, N, D)
    sq_dist = (diff * diff).sum(dim=-1)  # (m, m, N)
    scores = torch.exp(-(sq_dist / h) / h).sum(dim=0)  # (m, N); h divided twice, as in numpy
    tied = _is_tie(scores, scores.amax(dim=0, keepdim=True))
    neg_inf = torch.full_like(scores, float("-inf"))
    tied_weight = torch.where(tied, ctx.weights.unsqueeze(1).expand_as(scores), neg_inf)
    tied = tied & (tied_weight == tied_weight.amax(dim=0, keepdim=True))
    order = torch.arange(m, dtype=torch.int64).unsqueeze(1).expand(tied.shape)
    winner = torch.where(tied, order, torch.full_like(order, -1)).amax(dim=0)  # (N,) last tied
    index = winner.view(1, -1, 1).expand(1, actions.shape[1], actions.shape[2])
    return actions.gather(0, index).squeeze(0)


def elimination(actions: Tensor, ctx: GraphContext) -> Tensor:
    """STE: drop the member farthest from the mean of those left until two remain; their mean.

    Equal distances drop the lexicographically largest action, as the numpy kernel does.
    """
    m, _, n_dims = actions.shape
    alive = torch.ones_like(actions[..., :1])  # (m, N, 1)
    members = torch.arange(m, dtype=torch.int64).unsqueeze(1)  # (m, 1)
    for _ in range(m - 2):
        centre = _member_mean(actions, alive)  # (N, D)
        sq = ((actions - centre) ** 2).sum(dim=-1)  # (m, N)
        sq_dist = torch.where(alive[..., 0] > 0, sq, torch.full_like(sq, float("-inf")))
        farthest = sq_dist == sq_dist.amax(dim=0, keepdim=True)
        for d in range(n_dims):
            value = torch.where(farthest, actions[..., d], torch.full_like(sq, float("-inf")))
            farthest = farthest & (value == value.amax(dim=0, keepdim=True))
        dropped = torch.argmax(farthest.to(torch.int32), dim=0)  # (N,) the first such member
        alive = alive * (members != dropped.unsqueeze(0)).to(actions.dtype).unsqueeze(-1)
    return _member_mean(actions, alive)


def weighted_average(actions: Tensor, ctx: GraphContext) -> Tensor:
    """sum_i w_i a_i / sum_i w_i; weights summing to 0 give the plain mean (decided at export)."""
    if ctx.weights_sum_to_zero:
        return average(actions, ctx)
    w = ctx.weights / ctx.weights.max()
    return _member_mean(actions, w.view(-1, 1, 1))


# name -> tensor kernel; every registered strategy whose math is a tensor program
GRAPH_KERNELS: dict[str, GraphKernel] = {
    "majority_vote": majority_vote,
    "soft_vote": soft_vote,
    "average": average,
    "binning": binning,
    "density": density,
    "elimination": elimination,
    "weighted_average": weighted_average,
}

# name -> why a registered strategy cannot be one graph (none of today's strategies)
NOT_TENSOR_PROGRAMS: dict[str, str] = {}


class NotExportable(ValueError):
    """A strategy (or bundle) that cannot become one graph: the message says why."""


def graph_kernel(name: str) -> GraphKernel:
    """The tensor kernel of strategy ``name``; :class:`NotExportable` saying why when none."""
    if name not in STRATEGIES:
        raise NotExportable(f"unknown strategy {name!r}; choose from {sorted(STRATEGIES)}")
    kernel = GRAPH_KERNELS.get(name)
    if kernel is None:
        why = NOT_TENSOR_PROGRAMS.get(name, "it has no tensor kernel in seerl.graph.strategies")
        exportable = sorted(n for n in GRAPH_KERNELS if n in STRATEGIES)
        raise NotExportable(
            f"strategy {name!r} cannot be exported as a graph: {why}; exportable: {exportable}"
        )
    return kernel


def box_diagonal(low: Tensor, high: Tensor) -> float | None:
    """The diagonal of a bounded box (1 when it is 0), None when a bound is infinite."""
    span = high - low
    if not bool(torch.isfinite(span).all()):
        return None
    diagonal = float(torch.sqrt((span**2).sum()))
    return diagonal if diagonal > 0 else 1.0


def agreement(
    kind: str,
    members: Tensor,
    chosen: Tensor,
    low: Tensor | None = None,
    high: Tensor | None = None,
    diagonal: float | None = None,
) -> Tensor:
    """``seerl.strategies.agreement_checked`` as a tensor program: (N,) float64 in [0, 1].

    ``members`` (m, N) int64 or (m, N, D) float64; ``chosen`` (N,) or (N, D) float64; for a box,
    ``low``/``high`` (D,) float64 and ``diagonal`` from :func:`box_diagonal` (settled at export).
    """
    if kind == "discrete":
        return (members == chosen.unsqueeze(0)).to(torch.float64).mean(dim=0)
    assert low is not None and high is not None
    scale: Tensor | float
    if diagonal is not None:
        scale = diagonal
    else:  # a dimension without finite bounds uses the extent of the members' own actions
        bounded = torch.isfinite(low) & torch.isfinite(high)
        extent = torch.where(bounded, high - low, members.amax(dim=0) - members.amin(dim=0))
        diag = torch.sqrt((extent**2).sum(dim=-1))  # (N,)
        scale = torch.where(diag > 0, diag, torch.ones_like(diag))
    mean_dist = torch.sqrt(((members - chosen.unsqueeze(0)) ** 2).sum(dim=-1)).mean(dim=0)
    return (1.0 - mean_dist / scale).clamp(0.0, 1.0)
