"""Live serving statistics for the page: request rate, p50/p99 per strategy, errors (GET /stats).

Read from the same Prometheus registry as ``/metrics`` (:mod:`server.metrics`), so the two never
disagree. Rates and quantiles cover a sliding window: each read keeps a sample of the cumulative
counters, and the answer is the difference to the newest earlier sample at least ``WINDOW_S``
old (to the server start while none is that old). Quantiles are estimated from the histogram buckets the way Prometheus' ``histogram_quantile`` does (linear
interpolation inside the bucket that holds the rank). Counts are per process: with several
uvicorn workers or Ray replicas, each answers for itself (as ``/metrics`` does).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from pydantic import BaseModel, Field

from server.metrics import LATENCY_BUCKETS, ServerMetrics

WINDOW_S = 10.0  # the sliding window of rates and quantiles
MIN_SAMPLE_GAP_S = 0.5  # reads closer together than this share one sample
BOUNDS = (*LATENCY_BUCKETS, math.inf)  # upper bounds of the latency histogram's buckets (s)


def histogram_quantile(
    q: float, bounds: Sequence[float], cumulative: Sequence[float]
) -> float | None:
    """The q-quantile (0..1) of a histogram given its bucket upper bounds and cumulative counts.

    ``bounds`` are increasing and end with +inf; ``cumulative[i]`` counts observations <= bounds[i].
    Linear interpolation inside the bucket holding rank q * total (the first bucket starts at 0);
    a rank in the +inf bucket gives the largest finite bound. None when the histogram is empty.
    """
    if not 0.0 <= q <= 1.0:
        raise ValueError(f"quantile must be in [0, 1], got {q}")
    if len(bounds) != len(cumulative) or not bounds:
        raise ValueError("bounds and cumulative counts must be non-empty and of equal length")
    total = cumulative[-1]
    if total <= 0:
        return None
    rank = q * total
    for i, (bound, count) in enumerate(zip(bounds, cumulative, strict=True)):
        if count >= rank and count > 0:
            if math.isinf(bound):
                return float(bounds[i - 1]) if i > 0 else None
            lower = 0.0 if i == 0 else float(bounds[i - 1])
            below = 0.0 if i == 0 else float(cumulative[i - 1])
            inside = count - below
            return lower + (bound - lower) * ((rank - below) / inside if inside > 0 else 1.0)
    return float(bounds[-2]) if len(bounds) > 1 else None


@dataclass(frozen=True)
class Sample:
    """Cumulative counters at one moment (monotonic seconds)."""

    t: float
    requests: dict[tuple[str, str], float]  # (strategy, status) -> count, transports summed
    buckets: dict[str, list[float]]  # strategy -> cumulative latency bucket counts
    errors: dict[tuple[str, str], float]  # (route, status) -> count


def read_sample(metrics: ServerMetrics, t: float) -> Sample:
    """The counters of ``metrics`` now (via the registry's public collect())."""
    requests: dict[tuple[str, str], float] = {}
    buckets: dict[str, dict[float, float]] = {}
    errors: dict[tuple[str, str], float] = {}
    for metric in metrics.requests.collect():
        for s in metric.samples:
            if s.name.endswith("_total"):
                key = (s.labels["strategy"], s.labels["status"])
                requests[key] = requests.get(key, 0.0) + s.value
    for metric in metrics.latency.collect():
        for s in metric.samples:
            if s.name.endswith("_bucket"):
                per = buckets.setdefault(s.labels["strategy"], {})
                le = float(s.labels["le"])
                per[le] = per.get(le, 0.0) + s.value
    for metric in metrics.errors.collect():
        for s in metric.samples:
            if s.name.endswith("_total"):
                key = (s.labels["route"], s.labels["status"])
                errors[key] = errors.get(key, 0.0) + s.value
    return Sample(
        t=t,
        requests=requests,
        buckets={k: [v[b] for b in sorted(v)] for k, v in buckets.items()},
        errors=errors,
    )


class StrategyStats(BaseModel):
    strategy: str = Field(description="strategy label ('invalid' for unknown names)")
    requests: int = Field(description="answered with 200 since the server started")
    errors: int = Field(description="answered with a 4xx/5xx since the server started")
    rate_per_s: float = Field(description="requests per second (all statuses) over the window")
    p50_ms: float | None = Field(description="median latency over the window, ms (None: no data)")
    p99_ms: float | None = Field(description="99th percentile latency over the window, ms")
    latency_over: str = Field(
        description="'window', or 'lifetime' when the window saw no answered request"
    )


class ErrorCount(BaseModel):
    route: str
    status: str
    count: int


class StatsResponse(BaseModel):
    """GET /stats: what the page's live panel shows, from the counters behind /metrics."""

    bundle: str | None = Field(description="id of the bundle being served")
    uptime_s: float = Field(description="seconds since the app was created")
    window_s: float = Field(
        description="seconds the rates and quantiles cover: from the newest earlier read at least "
        f"{WINDOW_S:g} s old (or from the server start) to now"
    )
    requests: int = Field(description="act requests answered with 200, all strategies")
    errors: int = Field(description="act requests answered with an error, all strategies")
    rate_per_s: float = Field(description="act requests per second over the window")
    in_flight: int = Field(description="act requests being processed now")
    strategies: list[StrategyStats]
    error_counts: list[ErrorCount] = Field(
        description="refused or failed requests by route and status (413, 503, 4xx of /act, ...)"
    )
    auto: dict[str, Any] | None = Field(
        default=None,
        description="strategy 'auto' where it is on: its bandit's table, as GET /info shows it "
        "(shared by every process of the state directory, unlike the counters above)",
    )


@dataclass
class StatsWindow:
    """Keeps the samples of the last ``window_s`` seconds and answers :class:`StatsResponse`."""

    window_s: float = WINDOW_S
    started: float = field(default_factory=time.monotonic)
    samples: deque[Sample] = field(default_factory=deque)

    def read(
        self,
        metrics: ServerMetrics,
        *,
        bundle: str | None,
        in_flight: int,
        now: float | None = None,
    ) -> StatsResponse:
        now = time.monotonic() if now is None else now
        current = read_sample(metrics, now)
        # The window's base: the newest sample at least window_s old (older ones are dropped);
        # the server start (all zero) while there is none, so a young window covers the uptime.
        cutoff = now - self.window_s
        while len(self.samples) >= 2 and self.samples[1].t <= cutoff:
            self.samples.popleft()
        if self.samples and self.samples[0].t <= cutoff:
            base = self.samples[0]
        else:
            base = Sample(self.started, {}, {}, {})
        if not self.samples or now - self.samples[-1].t >= MIN_SAMPLE_GAP_S:
            self.samples.append(current)
        return summarize(
            current,
            base,
            bundle=bundle,
            in_flight=in_flight,
            uptime_s=now - self.started,
        )


def summarize(
    current: Sample,
    base: Sample,
    *,
    bundle: str | None,
    in_flight: int,
    uptime_s: float,
) -> StatsResponse:
    """The difference of two samples as the /stats answer (pure: no clock, no registry reads)."""
    bounds = BOUNDS
    dt = max(current.t - base.t, 1e-9)
    strategies = sorted({s for s, _ in current.requests})
    rows = []
    for name in strategies:
        ok = current.requests.get((name, "200"), 0.0)
        total = sum(v for (s, _), v in current.requests.items() if s == name)
        total_before = sum(v for (s, _), v in base.requests.items() if s == name)
        now_buckets = current.buckets.get(name, [0.0] * len(bounds))
        old_buckets = base.buckets.get(name, [0.0] * len(bounds))
        window = [a - b for a, b in zip(now_buckets, old_buckets, strict=True)]
        scope = "window" if window and window[-1] > 0 else "lifetime"
        counts = window if scope == "window" else now_buckets
        p50, p99 = (histogram_quantile(q, bounds, counts) for q in (0.5, 0.99))
        rows.append(
            StrategyStats(
                strategy=name,
                requests=int(ok),
                errors=int(total - ok),
                rate_per_s=max(total - total_before, 0.0) / dt,
                p50_ms=None if p50 is None else p50 * 1000.0,
                p99_ms=None if p99 is None else p99 * 1000.0,
                latency_over=scope,
            )
        )
    all_now = sum(current.requests.values())
    all_before = sum(base.requests.values())
    return StatsResponse(
        bundle=bundle,
        uptime_s=uptime_s,
        window_s=dt,
        requests=sum(r.requests for r in rows),
        errors=sum(r.errors for r in rows),
        rate_per_s=max(all_now - all_before, 0.0) / dt,
        in_flight=in_flight,
        strategies=rows,
        error_counts=[
            ErrorCount(route=route, status=status, count=int(count))
            for (route, status), count in sorted(current.errors.items())
            if count > 0
        ],
    )
