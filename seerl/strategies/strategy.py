"""What a strategy is: its record (``Strategy``), what its kernel may use (``Context``), its kind,
and the error for params the record refuses (``ParamsError``).

The bottom of ``seerl.strategies``: it imports nothing of the package, and the checks, the kernels
and the aggregation all import it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Literal

import numpy as np

Kind = Literal["discrete", "continuous"]


@dataclass(frozen=True)
class Context:
    """What a kernel may use besides the member actions; built and checked by aggregate_batch."""

    low: np.ndarray  # (D,) float64, -inf where unbounded; empty for discrete strategies
    high: np.ndarray  # (D,) float64, +inf where unbounded; empty for discrete strategies
    probs: np.ndarray | None  # (m, N, n_actions) float64, discrete strategies only
    weights: np.ndarray | None  # (m,) float64 >= 0: the members' selection weights
    params: Mapping[str, Any]  # the strategy's defaults updated with the caller's params
    seed: int | None = None  # seeds ``rng``
    # one seed per observation: row n draws as a one-row call with seed row_seeds[n] would
    row_seeds: tuple[int, ...] | None = None
    # a vote's tie goes to the smallest tied action, no draw (a deterministic request without a
    # seed: what the ONNX graph does, seerl.graph.strategies.TIE_RULE)
    smallest_tie: bool = False

    @cached_property
    def rng(self) -> np.random.Generator:
        """np.random.default_rng(seed), built on first use (only vote tie breaks draw from it)."""
        return np.random.default_rng(self.seed)

    def uniforms(self, n: int) -> np.ndarray:
        """(n,) uniform draws in [0, 1), one per observation: from ``rng``, or with
        ``row_seeds`` the first draw of ``default_rng(row_seeds[i])`` for row i (so a batch of
        episodes breaks each row's ties as that row alone, seeded, would)."""
        if self.smallest_tie:
            return np.zeros(n)  # index 0 of the sorted tied actions: the smallest
        if self.row_seeds is None:
            return self.rng.random(n)
        if len(self.row_seeds) != n:
            raise ValueError(f"row_seeds has {len(self.row_seeds)} seeds for {n} observations")
        return np.array([np.random.default_rng(s).random() for s in self.row_seeds])


# A kernel gets checked actions, (m, N) int64 (discrete) or (m, N, D) float64 (continuous), and
# returns (N,) int64 or (N, D) float64 (unclipped).
Kernel = Callable[[np.ndarray, Context], np.ndarray]


@dataclass(frozen=True)
class Param:
    """One strategy parameter: its default, the JSON Schema of the values it accepts (what the
    server's OpenAPI document publishes) and the check that turns an accepted value into its type
    (``coerce(name, value)``, a ValueError saying what was expected otherwise)."""

    default: Any
    schema: Mapping[str, Any] = field(hash=False)
    coerce: Callable[[str, Any], Any] = field(repr=False)


class ParamsError(ValueError):
    """Params a strategy's record refuses (``Strategy.resolve_params``); ``strategy`` names it,
    so a caller can say whose params they were (the server's 422 does)."""

    def __init__(self, message: str, strategy: str) -> None:
        super().__init__(message, strategy)  # both in args: the error pickles (Ray) as it is
        self.strategy = strategy

    def __str__(self) -> str:
        return str(self.args[0])


@dataclass(frozen=True)
class Strategy:
    """A registered ensemble strategy: its name, the action kind it fits, its parameters and its
    kernel. Adding a strategy is its kernel and this record in ``seerl.strategies.kernels``, plus
    its tensor kernel in ``seerl.graph.strategies`` or the reason it has none (docs/architecture.md,
    "Where to add things"); every caller gets the record from ``ServedEnsemble.resolve``."""

    name: str
    kind: Kind
    params: Mapping[str, Param] = field(hash=False)  # callers override the defaults per request
    description: str
    fn: Kernel = field(repr=False)  # the batched kernel; call it through aggregate_batch
    needs_probs: bool = False  # True when the members' action probabilities are required

    @property
    def defaults(self) -> dict[str, Any]:
        """Each parameter's default value."""
        return {name: p.default for name, p in self.params.items()}

    def resolve_params(self, params: Mapping[str, Any] | None) -> dict[str, Any]:
        """The defaults updated with ``params``, each value checked and coerced by its record;
        a :class:`ParamsError` (a ValueError) naming what was expected otherwise (the one message
        for a bad parameter)."""
        if params is None:
            return self.defaults
        if not isinstance(params, Mapping):
            raise ParamsError(f"params must be a mapping; got {type(params).__name__}", self.name)
        unknown = sorted(set(params) - set(self.params))
        if unknown:
            accepted = self.defaults or "no params"
            raise ParamsError(
                f"unknown params {unknown} for strategy {self.name!r}; it accepts {accepted}",
                self.name,
            )
        resolved = self.defaults
        for name, value in params.items():
            try:
                resolved[name] = self.params[name].coerce(name, value)
            except ValueError as exc:  # the check's own message, kept whole
                raise ParamsError(str(exc), self.name) from None
        return resolved
