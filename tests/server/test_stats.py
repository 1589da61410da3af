"""server.stats: quantiles from histogram buckets, and the sliding window of GET /stats."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.metrics import ServerMetrics
from server.stats import BOUNDS, StatsWindow, histogram_quantile


def test_quantile_interpolates_inside_the_bucket():
    bounds = [1.0, 2.0, 4.0, math.inf]
    # 10 observations in (0, 1], 10 in (1, 2], none above
    cumulative = [10, 20, 20, 20]
    assert histogram_quantile(0.5, bounds, cumulative) == pytest.approx(1.0)
    assert histogram_quantile(0.25, bounds, cumulative) == pytest.approx(0.5)
    assert histogram_quantile(0.75, bounds, cumulative) == pytest.approx(1.5)
    assert histogram_quantile(1.0, bounds, cumulative) == pytest.approx(2.0)


def test_quantile_edge_cases():
    bounds = [1.0, 2.0, math.inf]
    assert histogram_quantile(0.5, bounds, [0, 0, 0]) is None  # empty
    assert histogram_quantile(0.99, bounds, [0, 0, 5]) == 2.0  # all above the last finite bound
    with pytest.raises(ValueError, match="quantile"):
        histogram_quantile(1.5, bounds, [1, 1, 1])
    with pytest.raises(ValueError, match="equal length"):
        histogram_quantile(0.5, bounds, [1, 1])


def test_quantiles_of_a_real_histogram_bracket_the_sample_quantiles():
    metrics = ServerMetrics()
    values = np.random.default_rng(0).lognormal(np.log(0.002), 0.8, size=2000)
    for v in values:
        metrics.request_done("http", "average", "200", float(v), route="/act")
    stats = StatsWindow(started=0.0).read(metrics, bundle="b", in_flight=0, now=1.0)
    (row,) = stats.strategies
    for q, got in ((0.5, row.p50_ms), (0.99, row.p99_ms)):
        exact = float(np.quantile(values, q))
        # the estimate lies in the bucket that holds the exact quantile
        upper = next(b for b in BOUNDS if b >= exact)
        lower = max([0.0, *(b for b in BOUNDS if b < exact)])
        assert lower * 1000 <= got <= upper * 1000


def test_window_rates_and_quantiles_forget_old_requests():
    metrics = ServerMetrics()
    window = StatsWindow(window_s=10.0, started=0.0)
    for _ in range(20):
        metrics.request_done("http", "average", "200", 0.0002, route="/act")
    first = window.read(metrics, bundle="b", in_flight=0, now=4.0)
    assert first.window_s == 4.0  # younger than the window: since the start
    assert first.strategies[0].rate_per_s == pytest.approx(20 / 4.0)
    assert first.strategies[0].p99_ms <= 0.25

    for _ in range(6):  # later, slower requests, plus a refusal
        metrics.request_done("ws", "average", "200", 0.04, route="/act/ws")
    metrics.request_done("http", "average", "422", 0.001, route="/act")
    young = window.read(metrics, bundle="b", in_flight=2, now=12.0)
    assert young.window_s == 12.0  # no read is 10 s old yet
    assert young.strategies[0].rate_per_s == pytest.approx(27 / 12.0)
    assert young.in_flight == 2 and young.uptime_s == 12.0

    later = window.read(metrics, bundle="b", in_flight=0, now=16.0)
    (row,) = later.strategies
    assert later.window_s == 12.0  # since the read at t = 4
    assert row.rate_per_s == pytest.approx(7 / 12.0)
    assert (row.requests, row.errors) == (26, 1)  # lifetime counts, transports summed
    assert row.latency_over == "window" and 25.0 <= row.p50_ms <= 50.0  # the fast ones are gone
    assert [(e.route, e.status, e.count) for e in later.error_counts] == [("/act", "422", 1)]

    quiet = window.read(metrics, bundle="b", in_flight=0, now=40.0)
    (row,) = quiet.strategies
    assert quiet.window_s == 24.0 and row.rate_per_s == 0.0  # nothing since the read at t = 16
    assert row.latency_over == "lifetime" and row.p50_ms is not None
    assert len(window.samples) <= 2  # old samples are dropped
