"""Ensemble strategies: combine the m member actions for an observation into one (docs/architecture.md).

The package's modules import one way only, each from those above it in this list:
``strategy`` (the ``Strategy`` record, ``Context``, ``Kind``, ``ParamsError``), ``checks``
(input checks), ``kernels`` (the pure kernels and the ``STRATEGIES`` registry), ``aggregation``
(check, run the kernel, clip) and, beside them, ``agreement`` (how far the members agree with the
result).
"""

from seerl.strategies.aggregation import aggregate, aggregate_batch, aggregate_checked
from seerl.strategies.agreement import agreement, agreement_batch
from seerl.strategies.kernels import STRATEGIES, get_strategy, strategies_for
from seerl.strategies.strategy import Context, ParamsError, Strategy

__all__ = [
    "STRATEGIES",
    "Context",
    "ParamsError",
    "Strategy",
    "aggregate",
    "aggregate_batch",
    "aggregate_checked",
    "agreement",
    "agreement_batch",
    "get_strategy",
    "strategies_for",
]
