"""The confirmation gate's rule as experiments/e8/gate/gate.py scores it on a run's record."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.scripts import load_script

GATE = Path(__file__).resolve().parents[1] / "experiments" / "e8" / "gate" / "gate.py"


def _gate():
    return load_script("experiments/e8/gate/gate.py", "e8_gate")


def _doc(winner: dict, confirmation: list[dict], default: float, last: float) -> dict:
    return {
        "run": "LunarLander-v3__a2c__seerl__seed99",
        "last_member": 4,
        "episodes": 100,
        "seed": 500000,
        "mean": {"default": default, "member/4": last, "member/1": default},
        "decision": {"winner": winner, "confirmation": confirmation},
    }


SNAP1 = {"name": "snapshot 1", "kind": "snapshot", "members": [1]}
SNAP4 = {"name": "snapshot 4", "kind": "snapshot", "members": [4]}


def test_a_winner_that_loses_on_confirmation_gives_way_to_the_last_snapshot():
    doc = _doc(SNAP1, [dict(SNAP1, mean=-25.3), dict(SNAP4, mean=-4.9)], default=5.8, last=55.7)
    run = _gate().gate_run(doc)
    assert run["gate_serves"] == "last snapshot"
    assert run["gated default"] == 55.7 and run["shipped default"] == 5.8


def test_a_winner_that_holds_on_confirmation_is_kept():
    doc = _doc(SNAP1, [dict(SNAP1, mean=171.0), dict(SNAP4, mean=1.4)], default=145.7, last=-9.8)
    run = _gate().gate_run(doc)
    assert run["gate_serves"] == "winner" and run["gated default"] == 145.7


def test_a_last_snapshot_winner_needs_no_comparison():
    doc = _doc(SNAP4, [dict(SNAP4, mean=10.0)], default=3.0, last=3.0)
    assert _gate().gate_run(doc)["reason"] == "the winner is the last snapshot"


def test_a_record_without_both_confirmations_is_refused():
    doc = _doc(SNAP1, [dict(SNAP1, mean=1.0)], default=1.0, last=2.0)
    with pytest.raises(ValueError, match="no confirmation of both"):
        _gate().gate_run(doc)
