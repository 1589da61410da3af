"""The tail of a return distribution: CVaR, the mean of the worst episodes.

``rank_by="cvar10"`` (the decision, ``trainer.selection.decision``; the server's ``auto``,
``seerl.bandit``) ranks candidates by the mean of their worst 10 % of episodes instead of their
mean: for a user whose robot must not fall, a policy that never fails beats one that scores more
on average but fails now and then.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

RANK_BY = ("mean", "cvar10")
CVAR_LEVEL = 0.1


def cvar(returns: Sequence[float], level: float = CVAR_LEVEL) -> float:
    """The mean of the worst ceil(level * n) returns (at least one); ValueError when empty."""
    if not returns:
        raise ValueError("cvar of no returns")
    if not 0.0 < level <= 1.0:
        raise ValueError(f"level must be in (0, 1], got {level}")
    worst = sorted(float(r) for r in returns)[: max(1, math.ceil(level * len(returns)))]
    return math.fsum(worst) / len(worst)


def rank_value(returns: Sequence[float], rank_by: str) -> float:
    """What ``rank_by`` ranks a candidate by; ValueError naming the choices for another name."""
    if rank_by == "mean":
        return math.fsum(float(r) for r in returns) / len(returns)
    if rank_by == "cvar10":
        return cvar(returns)
    raise ValueError(f"unknown rank_by {rank_by!r}; choose from {list(RANK_BY)}")
