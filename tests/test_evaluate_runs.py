"""experiments/evaluate_runs.py on a real two-protocol grid: the run that took its snapshots from
another copies that run's single-policy episodes only where they are the same policy, and what
it copies is what playing them again gives."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

from tests.scripts import load_script
from trainer.experiments.grid import RunSpec, run_one

ROOT = Path(__file__).resolve().parents[1]


E = load_script("experiments/evaluate_runs.py", "evaluate_runs")
SPEC = RunSpec(
    "CartPole-v1", "a2c", "seerl", 5, 640, cycles=4, members=2, n_envs=1,
    eval_episodes=2, decide_episodes=2, confirm_episodes=0, episodes=2,
    settings={"n_steps": 8, "reservoir_size": 64},
)  # fmt: skip
PAPER = replace(SPEC, method="seerl-paper")


def test_the_papers_protocol_reuses_the_shipped_runs_member_episodes(tmp_path):
    grid = tmp_path / "grid"
    for spec in (SPEC, PAPER):
        run_one(spec, str(grid / spec.name))
    out = tmp_path / "results"
    assert E.main([str(grid), "--out", str(out), "--episodes", "4", "--seed", "700"]) == 0
    shipped = json.loads((out / f"{SPEC.name}.json").read_text())
    paper = json.loads((out / f"{PAPER.name}.json").read_text())
    assert shipped["reused_from"] is None and shipped["reused"] == []
    assert paper["reused_from"] == SPEC.name and paper["training_from"] == SPEC.name
    members = [f"member/{k}" for k in range(4)]
    assert set(members) <= set(paper["reused"])
    assert not any(label.startswith(("ensemble/", "default")) for label in paper["reused"])
    for label in members:
        assert paper["returns"][label] == shipped["returns"][label]
    # what was copied is what playing the paper run's own bundle gives on those seeds
    alone = E.evaluate_policies(
        grid / PAPER.name / "bundle", episodes=4, seed=700, subsets=False, subset_strategies=None
    )
    assert alone["reused"] == []
    for label in members:
        assert alone["returns"][label] == paper["returns"][label], label
    # other seeds: nothing is reused
    other = tmp_path / "other"
    other.mkdir()
    (other / f"{SPEC.name}.json").write_text(json.dumps(shipped))
    assert E.shared_episodes(grid / PAPER.name, other, episodes=4, seed=701) == ("", {})
