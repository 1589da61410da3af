"""Prometheus metrics on a per-app registry (two apps in one process never share counters)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram
from prometheus_client.core import GaugeMetricFamily
from prometheus_client.registry import Collector

from seerl.strategies import STRATEGIES

# Sub-millisecond buckets: a fused forward of small MLPs takes ~100 µs.
LATENCY_BUCKETS = (
    0.0001,
    0.00025,
    0.0005,
    0.001,
    0.0025,
    0.005,
    0.01,
    0.025,
    0.05,
    0.1,
    0.25,
    0.5,
    1.0,
    2.5,
)
BATCH_BUCKETS = (1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024)


def strategy_label(name: object) -> str:
    """Only registered names (and ``auto``) become label values (a client cannot blow up the
    cardinality)."""
    if name == "auto":
        return "auto"
    return name if isinstance(name, str) and name in STRATEGIES else "invalid"


class ServerMetrics:
    """The server's counters and histograms, registered on their own :class:`CollectorRegistry`."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        r = self.registry
        self.requests = Counter(
            "seerl_requests",
            "act requests answered, by transport, strategy and status code",
            ["transport", "strategy", "status"],
            registry=r,
        )
        self.latency = Histogram(
            "seerl_request_latency_seconds",
            "act latency from the decoded body to the answer payload (codecs excluded), by strategy",
            ["transport", "strategy"],
            buckets=LATENCY_BUCKETS,
            registry=r,
        )
        self.forward = Histogram(
            "seerl_forward_seconds",
            "time of one stacked ensemble forward",
            buckets=LATENCY_BUCKETS,
            registry=r,
        )
        self.batch_size = Histogram(
            "seerl_forward_batch_observations",
            "observations per stacked forward (micro-batches merge requests)",
            buckets=BATCH_BUCKETS,
            registry=r,
        )
        self.requests_per_forward = Histogram(
            "seerl_forward_requests",
            "requests merged into one stacked forward",
            buckets=BATCH_BUCKETS,
            registry=r,
        )
        self.errors = Counter(
            "seerl_errors",
            "refused or failed requests, by route and status code",
            ["route", "status"],
            registry=r,
        )
        self.in_flight = Gauge(
            "seerl_in_flight_requests", "act requests being processed (HTTP and WS)", registry=r
        )
        self.bundle = Gauge(
            "seerl_bundle_info", "the bundle being served (value 1)", ["bundle"], registry=r
        )
        self.reloads = Counter(
            "seerl_reloads", "bundle reloads, by outcome", ["outcome"], registry=r
        )

        # per label set: the request counter, then the latency histogram (200) or error counter
        self._children: dict[tuple[str, str, str], tuple[Any, Any]] = {}

    def request_done(
        self, transport: str, strategy: str, status: str, seconds: float, route: str
    ) -> None:
        """Count one act request: its counter, and its latency (200) or its error (otherwise).

        The labelled children are cached: ``labels()`` costs a few µs per call, per request.
        """
        key = (transport, strategy, status)
        children: tuple[Any, Any] | None = self._children.get(key)
        if children is None:
            made: tuple[Any, Any] = (
                self.requests.labels(transport=transport, strategy=strategy, status=status),
                self.latency.labels(transport=transport, strategy=strategy)
                if status == "200"
                else self.errors.labels(route=route, status=status),
            )
            children = self._children[key] = made
        counter, second = children
        counter.inc()
        if status == "200":
            second.observe(seconds)
        else:
            second.inc()

    def track_auto(self, read: Callable[[], dict[str, Any] | None]) -> None:
        """Export strategy auto's table at each scrape (``read``: its state, None where off)."""
        self.registry.register(_AutoCollector(read))

    def set_bundle(self, bundle_id: str) -> None:
        self.bundle.clear()
        self.bundle.labels(bundle=bundle_id).set(1)


class _AutoCollector(Collector):
    """strategy auto's bandit, read when Prometheus scrapes (per candidate: served episodes,
    mean, share of auto traffic; the conservative margin)."""

    def __init__(self, read: Callable[[], dict[str, Any] | None]) -> None:
        self.read = read

    def collect(self) -> Iterator[GaugeMetricFamily]:
        state = self.read()
        if state is None:
            return
        episodes = GaugeMetricFamily(
            "seerl_auto_episodes", "auto episodes reported, by candidate", labels=["candidate"]
        )
        mean = GaugeMetricFamily(
            "seerl_auto_mean_return", "mean return (prior + served), by candidate",
            labels=["candidate"],
        )  # fmt: skip
        share = GaugeMetricFamily(
            "seerl_auto_share", "share of auto episodes, by candidate", labels=["candidate"]
        )
        for arm in state["arms"]:
            episodes.add_metric([arm["name"]], arm["episodes"])
            mean.add_metric([arm["name"]], arm["mean"])
            share.add_metric([arm["name"]], arm["share"])
        yield episodes
        yield mean
        yield share
        yield GaugeMetricFamily(
            "seerl_auto_margin",
            "observed auto return minus (1 - alpha) x the decision's winner's, so far",
            value=state["margin"],
        )
