"""The bundle's learning-rate schedule record (seerl.lr_schedule) against Eq. 1."""

from __future__ import annotations

import math

import pytest

from seerl.bundle import verify_bundle
from seerl.embedded import embedded_bundles
from seerl.lr_schedule import LrSchedule, cyclic_cosine_lr, read_schedule


def eq1(t: int, alpha0: float, total: int, cycles: int) -> float:
    c = math.ceil(total / cycles)
    return alpha0 / 2 * (math.cos(math.pi * ((t - 1) % c) / c) + 1)


def test_cyclic_rate_is_eq1_and_restarts_each_cycle():
    s = LrSchedule("cyclic_cosine", alpha0=0.01, timesteps=1001, cycles=4)
    assert s.cycle_length == 251
    for t in (1, 2, 125, 251, 252, 600, 1001):
        assert s.rate(t) == pytest.approx(eq1(t, 0.01, 1001, 4))
        assert s.rate(t) == cyclic_cosine_lr(t, alpha0=0.01, total=1001, cycles=4)
    assert s.rate(252) == pytest.approx(0.01)  # warm restart at the start of cycle 2
    assert s.rate(251) < 0.01 * 1e-3  # annealed at the end of cycle 1


def test_curve_holds_every_cycle_start_and_end():
    s = LrSchedule("cyclic_cosine", alpha0=1.0, timesteps=1000, cycles=5)
    steps = [t for t, _ in s.curve(points_per_cycle=10)]
    assert steps == sorted(steps) and steps[0] == 1 and steps[-1] == 1000
    for k in range(5):
        assert k * 200 + 1 in steps and (k + 1) * 200 in steps
    for t, a in s.curve(10):
        assert a == pytest.approx(eq1(t, 1.0, 1000, 5))


def test_constant_schedule():
    s = LrSchedule("constant", alpha0=3e-4, timesteps=100, cycles=2)
    assert {a for _, a in s.curve()} == {3e-4}


@pytest.mark.parametrize(
    "kwargs",
    [
        {"type": "step", "alpha0": 1.0, "timesteps": 10, "cycles": 2},
        {"type": "constant", "alpha0": 0.0, "timesteps": 10, "cycles": 2},
        {"type": "constant", "alpha0": 1.0, "timesteps": 10, "cycles": 11},
    ],
)
def test_bad_schedules_are_refused(kwargs):
    with pytest.raises(ValueError, match="schedule"):
        LrSchedule(**kwargs)


def test_read_schedule_prefers_the_record_then_the_algorithm_fields():
    record = {"type": "constant", "alpha0": 0.5, "timesteps": 40, "cycles": 4, "cycle_length": 10}
    algorithm = {"lr_max": 0.1, "timesteps": 100, "cycles": 5, "baseline": "none"}
    s, why = read_schedule({"schedule": record, "algorithm": algorithm})
    assert why is None and s == LrSchedule("constant", 0.5, 40, 4)
    s, why = read_schedule({"algorithm": algorithm})
    assert why is None and s == LrSchedule("cyclic_cosine", 0.1, 100, 5)
    s, _ = read_schedule({"algorithm": {**algorithm, "baseline": "independent"}})
    assert s is not None and s.type == "constant"


def test_read_schedule_says_what_is_missing():
    s, why = read_schedule({"algorithm": {"name": "test"}})
    assert s is None
    assert "algorithm.alpha0" in why and "algorithm.timesteps" in why and "algorithm.cycles" in why
    s, why = read_schedule({"schedule": {"type": "cyclic_cosine", "alpha0": 0.1}})
    assert s is None and "timesteps" in why and "cycles" in why
    s, why = read_schedule(
        {"algorithm": {"lr_max": 1, "timesteps": 9, "cycles": 3, "baseline": "x"}}
    )
    assert s is None and "'x'" in why
    s, why = read_schedule({"schedule": {"type": "cyclic_cosine", "alpha0": "a", "timesteps": 9,
                                         "cycles": 3}})  # fmt: skip
    assert s is None and "cannot be read" in why


@pytest.mark.parametrize("name", sorted(embedded_bundles()))
def test_embedded_bundles_record_their_schedule(name):
    """The shipped manifests carry ``schedule``, consistent with their algorithm fields, and
    still verify (the manifest is not among the hashed files)."""
    manifest = verify_bundle(embedded_bundles()[name])
    record, _ = read_schedule(manifest)
    derived, _ = read_schedule({k: v for k, v in manifest.items() if k != "schedule"})
    assert "schedule" in manifest and record is not None and record == derived
    assert manifest["schedule"]["cycle_length"] == record.cycle_length
    snapshots = [m for m in manifest["members"] if m.get("kind", "snapshot") == "snapshot"]
    steps = [m["step"] for m in snapshots]
    assert steps == [(k + 1) * record.cycle_length for k in range(record.cycles)]
