"""seerl.rundir.RunDir on a real tiny run directory: trained, selected and exported."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from seerl import rundir
from seerl.rundir import RunDir
from tests.trainer.helpers import tiny_config
from trainer.selection.select import select_and_export
from trainer.snapshots.store import list_snapshots
from trainer.training.train import train


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("rundir") / "run"
    train(tiny_config("a2c", 300, 3, members=2, settings={"n_steps": 10}), run)
    select_and_export(run, progress=False)
    return run


def test_rundir_reads_what_training_wrote(run_dir: Path) -> None:
    run = RunDir(run_dir)
    assert run.config["algo"] == "a2c" and run.config["cycles"] == 3
    assert run.snapshots == list_snapshots(run_dir)  # the trainer's own reader agrees
    assert [s["cycle"] for s in run.snapshots] == [1, 2, 3]
    assert all(
        (rundir.snapshot_dir(run_dir, s["cycle"]) / rundir.MODEL).is_file() for s in run.snapshots
    )
    steps = run.progress["time/total_timesteps"]
    assert np.all(np.diff(steps[np.isfinite(steps)]) >= 0) and np.nanmax(steps) == 300
    assert run.bundle == run_dir / rundir.BUNDLE
    assert len(run.selection["chosen"]) == 2
    assert np.asarray(run.selection["kl_mean"], dtype=float).shape == (3, 3)
    assert len(run.selection["w"]) == 3
    assert (run_dir / rundir.TRANSITIONS).is_file()


def test_rundir_without_a_bundle(run_dir: Path, tmp_path: Path) -> None:
    bare = tmp_path / "bare"
    bare.mkdir()
    (bare / rundir.CONFIG_FILE).write_text((run_dir / rundir.CONFIG_FILE).read_text())
    run = RunDir(bare)
    assert run.bundle is None and run.selection is None and run.manifest is None
    assert run.snapshots == [] and run.progress is None


def test_rundir_errors_are_clear(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="does not exist"):
        RunDir(tmp_path / "nope")
    (tmp_path / rundir.CONFIG_FILE).write_text("{not json")
    with pytest.raises(ValueError, match=r"config\.json: not valid JSON"):
        _ = RunDir(tmp_path).config


def test_report_renders_a_real_run(run_dir: Path, tmp_path: Path) -> None:
    from clients.report import write_report

    result = write_report(run_dir, tmp_path / "report")
    assert {
        "lr_schedule.png",
        "training_curve.png",
        "kl_heatmap.png",
        "selection_weights.png",
    } <= set(result.plots)
    assert set(result.skipped) == {"evaluation.png"}
    page = result.markdown.read_text()
    assert "run: a2c on CartPole-v1" in page and "snapshots: 3" in page
