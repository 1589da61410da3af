"""Eq. 1 against hand-computed values."""

from __future__ import annotations

import math

import pytest

from trainer.schedule import CyclicSchedule, cycle_length, cyclic_cosine_lr


def test_cycle_length_is_ceil():
    assert cycle_length(1000, 5) == 200
    assert cycle_length(1001, 5) == 201
    assert cycle_length(7, 7) == 1


@pytest.mark.parametrize(
    ("t", "expected"),
    [
        (1, 1.0),  # cycle start: alpha0
        (51, 0.5 * (math.cos(math.pi * 50 / 200) + 1)),  # a quarter in: (cos(pi/4)+1)/2
        (101, 0.5),  # half way: cos(pi/2) = 0
        (200, 0.5 * (math.cos(math.pi * 199 / 200) + 1)),  # cycle end: the minimum
        (201, 1.0),  # restart
        (1000, 0.5 * (math.cos(math.pi * 199 / 200) + 1)),
    ],
)
def test_eq1_values(t, expected):
    assert cyclic_cosine_lr(t, alpha0=1.0, total=1000, cycles=5) == pytest.approx(expected)


def test_eq1_hand_computed_with_alpha0():
    # T = 10, M = 3: c = 4; t = 3 -> (t-1) mod 4 = 2 -> alpha0/2 (cos(pi/2) + 1) = alpha0/2
    assert cyclic_cosine_lr(3, alpha0=0.02, total=10, cycles=3) == pytest.approx(0.01)
    # t = 6 -> (5 mod 4) = 1 -> 0.01 * (cos(pi/4) + 1)
    assert cyclic_cosine_lr(6, alpha0=0.02, total=10, cycles=3) == pytest.approx(
        0.01 * (math.sqrt(0.5) + 1)
    )
    assert cyclic_cosine_lr(0, alpha0=0.02, total=10, cycles=3) == pytest.approx(0.02)


def test_minimum_at_every_cycle_end_and_monotone_within():
    total, cycles = 500, 5
    c = cycle_length(total, cycles)
    for i in range(1, cycles + 1):
        values = [
            cyclic_cosine_lr(t, alpha0=1.0, total=total, cycles=cycles)
            for t in range((i - 1) * c + 1, i * c + 1)
        ]
        assert values == sorted(values, reverse=True)
        assert values[-1] < 1e-3


def test_schedule_follows_counter_and_cap():
    s = CyclicSchedule(1e-3, total=1000, cycles=5)
    s.t = 101
    assert s(0.123) == pytest.approx(5e-4)  # progress_remaining is ignored
    s.t, s.cap = 230, 200  # a rollout straddles the end of cycle 1: clamped to its minimum
    assert s(1.0) == pytest.approx(cyclic_cosine_lr(200, alpha0=1e-3, total=1000, cycles=5))
