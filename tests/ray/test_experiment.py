"""``seerl experiment`` on Ray: the shipped 2 seeds x 2 methods grid as Ray tasks, then resumed."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests.ray.conftest import REPO, ray_env, require_ray
from trainer.experiments.grid import DONE, load_grid
from trainer.experiments.runner import run_grid

require_ray()

pytestmark = pytest.mark.ray

GRID = REPO / "experiments" / "grids" / "tiny.toml"


def test_grid_runs_as_ray_tasks_and_a_rerun_skips_them(tmp_path):
    out = tmp_path / "tiny"
    cmd = [sys.executable, "-m", "seerl.cli", "experiment", str(GRID), "--ray", "--num-cpus", "2"]
    proc = subprocess.Popen(
        [*cmd, "--out", str(out)],
        cwd=REPO,
        env=ray_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    output, _ = proc.communicate(timeout=420)
    assert proc.returncode == 0, output[-4000:]
    assert "4 to run as Ray tasks" in output
    grid = load_grid(GRID)
    assert len(grid.runs) == 4
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed"] == [] and summary["skipped"] == []
    assert {(r["method"], len(r["seeds"])) for r in summary["rows"]} == {("seerl", 2), ("plain", 2)}
    for spec in grid.runs:
        done = json.loads((out / spec.name / DONE).read_text())
        assert done["pid"] not in (proc.pid, os.getpid())  # ran in a Ray worker
        assert len(done["returns"]) == 3 and all(r > 0 for r in done["returns"])
        assert (out / spec.name / "bundle" / "manifest.json").is_file()
    assert "| CartPole-v1 | ppo | seerl | 2 |" in (out / "summary.md").read_text()

    again = run_grid(grid, out, use_ray=True)  # nothing pending: Ray is not even started
    assert sorted(again["skipped"]) == sorted(spec.name for spec in grid.runs)
    assert again["rows"] == summary["rows"]

    # an interrupted run (no done marker) resumes from its snapshots; the others are skipped
    victim = grid.runs[0].name
    (out / victim / DONE).unlink()
    resumed = run_grid(grid, out)
    assert len(resumed["skipped"]) == 3
    record = json.loads((out / victim / DONE).read_text())
    assert record["resumed"] is True and record["pid"] == os.getpid()  # local: in-process
