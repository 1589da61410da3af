"""A request's strategy, params and members resolved once: :class:`ResolvedRequest`.

``seerl.served.ServedEnsemble.resolve`` builds it (the strategy's name looked up once, its params
checked once by the record, the members turned into rows of the stack), and everything after it
takes the object as it is: the forward of its rows, ``ServedEnsemble.combine``, the answer.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from seerl.strategies import Strategy


@dataclass(frozen=True, eq=False)
class ResolvedRequest:
    """What one request combines, checked: the strategy's record, its params, the members."""

    strategy: Strategy  # the registered record, fitting the bundle's action kind
    params: dict[str, Any]  # strategy.resolve_params(...): the defaults with the request's values
    rows: np.ndarray  # (k,) rows of the member stack, in the order the request names them
    members: list[int]  # their snapshot indices, in the same order

    @property
    def name(self) -> str:
        """The strategy's name (what an answer reports)."""
        return self.strategy.name
