"""GET /stats: request rate, p50/p99 latency per strategy and errors, as JSON (the page polls it).

The same counters as ``/metrics`` (Prometheus text), summed over transports and differenced over
a sliding window (:mod:`server.stats`). Like ``/metrics`` it needs no API key.
"""

from __future__ import annotations

from fastapi import APIRouter

from server.state import State, auto_summary
from server.stats import StatsResponse

router = APIRouter(tags=["health"])


@router.get("/stats", response_model=StatsResponse)
async def stats(state: State) -> StatsResponse:
    """Live serving statistics over the last few seconds (per process, like /metrics)."""
    loaded = state.runtime.current
    answer = state.stats.read(
        state.metrics,
        bundle=None if loaded is None else loaded.id,
        in_flight=state.in_flight.act,
    )
    if loaded is not None:
        answer.auto = auto_summary(state, loaded)
    return answer
