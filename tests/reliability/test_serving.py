"""Load, reload under load and SIGTERM drain against a real ``seerl serve`` on 127.0.0.1."""

from __future__ import annotations

from tests.reliability.scenarios import load_scenario, reload_scenario, shutdown_scenario


def test_bounded_load_loses_nothing_and_memory_stays_flat(pair, work):
    figures, problems = load_scenario(pair[0], work, duration_s=10, connections=16)
    print(figures)
    assert problems == [], problems
    assert figures["failed"] == 0 and figures["requests"] > 100
    assert figures["rss_growth_pct"] < 5.0
    # Every request sent was answered and timed; the latency figures are order statistics of
    # those answers, so they must be ordered.
    assert figures["answered"] == figures["requests"]
    assert 0 < figures["p50_ms"] <= figures["p99_ms"] <= figures["max_ms"]


def test_reload_under_load_answers_only_from_live_bundles(pair, work):
    figures, problems = reload_scenario(pair, work, duration_s=8, connections=16)
    print(figures)
    assert problems == [], problems
    assert figures["failed"] == 0 and figures["mixed_bundle_answers"] == 0
    assert figures["answers_from_a_bundle_not_live"] == 0
    assert figures["reloads"] >= 4
    # Enough answers fell between two swaps for "exactly the live one" to have been checked.
    assert figures["answers_far_from_a_swap"] > 0


def test_sigterm_drains_in_flight_requests_and_exits_0(pair, work):
    figures, problems = shutdown_scenario(pair[0], work, connections=32, load_before_s=2.0)
    print(figures)
    assert problems == [], problems
    assert figures["in_flight_at_sigterm"] > 0 and figures["failed"] == 0
    assert figures["exit_code"] == 0 and figures["exit_after_s"] <= figures["grace_s"]
