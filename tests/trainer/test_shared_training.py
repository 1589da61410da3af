"""One training, two protocols: a grid's seerl-paper run takes its seerl sibling's snapshots, and
they are the snapshots it would have trained itself."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import pytest
import torch

from tests.trainer.helpers import tiny_config
from trainer.experiments.grid import RunSpec, run_one
from trainer.experiments.shared_training import MARKER, can_share, derive_run
from trainer.snapshots.store import list_snapshots, load_snapshot_model
from trainer.training.train import resolve_config, train

SPEC = RunSpec(
    "CartPole-v1", "a2c", "seerl", 3, 640, cycles=4, members=2, n_envs=1,
    eval_episodes=2, decide_episodes=2, confirm_episodes=0, episodes=2,
    settings={"n_steps": 8, "reservoir_size": 64},
)  # fmt: skip


def _weights(run_dir) -> list[dict[str, torch.Tensor]]:
    out = []
    for record in list_snapshots(run_dir):
        model, _ = load_snapshot_model(run_dir, record["cycle"])
        out.append(model.policy.state_dict())
    return out


def test_the_papers_protocol_takes_the_shipped_runs_snapshots_and_they_are_its_own(tmp_path):
    grid = tmp_path / "grid"
    shipped = run_one(SPEC, str(grid / SPEC.name))
    paper_spec = replace(SPEC, method="seerl-paper")
    paper = run_one(paper_spec, str(grid / paper_spec.name))
    assert shipped["training_from"] is None
    assert paper["training_from"] == SPEC.name
    derived = grid / paper_spec.name
    assert json.loads((derived / MARKER).read_text())["from"] == SPEC.name
    # its protocol measured nothing, so its records hold no measured return; the source keeps its
    assert all("eval" not in r for r in list_snapshots(derived))
    assert all(len(r["eval"]["returns"]) == 2 for r in list_snapshots(grid / SPEC.name))
    config = json.loads((derived / "config.json").read_text())
    assert (config["selector"], config["eval_episodes"], config["decide_episodes"]) == ("qp", 0, 0)
    selection = json.loads((derived / "bundle" / "selection.json").read_text())
    assert selection["selector"] == "qp" and selection.get("decision") is None
    # the same snapshots as the paper's protocol trained on its own, bit for bit
    alone = tmp_path / "alone"
    train(resolve_config(paper_spec.train_request()), alone)
    a, b = _weights(derived), _weights(alone)
    assert len(a) == len(b) == 4
    for k, (wa, wb) in enumerate(zip(a, b, strict=True)):
        for name in wa:
            assert torch.equal(wa[name], wb[name]), f"snapshot {k}: {name} differs"
    # deleting the source leaves the derived run whole (hard links, not references)
    shutil.rmtree(grid / SPEC.name)
    assert len(_weights(derived)) == 4


def test_without_a_finished_sibling_the_papers_protocol_trains_itself(tmp_path):
    paper_spec = replace(SPEC, method="seerl-paper")
    result = run_one(paper_spec, str(tmp_path / paper_spec.name))
    assert result["training_from"] is None
    assert not (tmp_path / paper_spec.name / MARKER).exists()
    assert len(list_snapshots(tmp_path / paper_spec.name)) == 4


def test_runs_that_train_otherwise_do_not_share(tmp_path):
    source = tiny_config("a2c", 640, 4, seed=3, eval_episodes=2)
    train(source, tmp_path / "source")
    other_rate = tiny_config("a2c", 640, 4, seed=3, alpha0=0.01, eval_episodes=0, selector="qp")
    more_games = tiny_config("a2c", 640, 4, seed=3, eval_episodes=5)
    qp = tiny_config("a2c", 640, 4, seed=3, eval_episodes=0, selector="qp", members=3)
    assert can_share(source.to_json(), qp.to_json())
    assert not can_share(source.to_json(), other_rate.to_json())
    assert not can_share(source.to_json(), more_games.to_json())  # a return cannot be made up
    with pytest.raises(ValueError, match=r"differ in \['alpha0'"):
        derive_run(tmp_path / "source", tmp_path / "target", other_rate)
    assert not (tmp_path / "target").exists()
    assert not list(tmp_path.glob(".target.derive-*"))  # nothing half-written is left
