"""`seerl report` on a synthetic run directory laid out as trainer/__init__.py describes."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from clients import plots
from clients.report import PLOTS, _eq1_schedule, load_run
from seerl.cli import main
from seerl.lr_schedule import cyclic_cosine_lr

TOTAL, CYCLES, LR_MAX = 10_000, 5, 3e-4


def make_run_dir(root: Path, bundle: Path) -> Path:
    """progress.csv, config.json, snapshots/cycle-*/snapshot.json, bundle/, eval.json."""
    run = root / "run"
    (run / "snapshots").mkdir(parents=True)
    steps = np.arange(100, TOTAL + 1, 100)
    lrs = [cyclic_cosine_lr(int(t), alpha0=LR_MAX, total=TOTAL, cycles=CYCLES) for t in steps]
    with open(run / "progress.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(
            ["time/total_timesteps", "train/learning_rate", "rollout/ep_rew_mean", "train/loss"]
        )
        for i, (t, lr) in enumerate(zip(steps, lrs, strict=True)):
            ret = "" if i == 0 else f"{-1500 + 0.1 * t:.3f}"  # SB3 leaves cells blank before data
            writer.writerow([int(t), f"{lr:.8g}", ret, "0.5"])
    config = {
        "env_id": "Pendulum-v1",
        "algo": "sac",
        "timesteps": TOTAL,
        "cycles": CYCLES,
        "alpha0": LR_MAX,
    }
    (run / "config.json").write_text(json.dumps(config))
    for i in range(1, CYCLES + 1):
        snap = run / "snapshots" / f"cycle-{i}"
        snap.mkdir()
        record = {
            "index": i - 1,
            "cycle": i,
            "step": i * TOTAL // CYCLES,
            "train_return": -1500 + 200.0 * i,
            "lr": 1e-8,
        }
        (snap / "snapshot.json").write_text(json.dumps(record))
    shutil.copytree(bundle, run / "bundle")
    # a decision as trainer.selection.decision records it (selection.json's form, episodes included)
    selection_path = run / "bundle" / "selection.json"
    selection = json.loads(selection_path.read_text())
    rows = [
        {"name": name, "kind": kind, "members": members, "episodes": 3, "mean": mean,
         "std": 5.0, "ci95": [mean - 12.4, mean + 12.4], "returns": [mean] * 3}
        for name, kind, members, mean in [("average", "strategy", [2, 3, 4], -300.0),
                                          ("snapshot 4", "snapshot", [4], -250.0)]
    ]  # fmt: skip
    selection["decision"] = {
        "winner": {"name": "snapshot 4", "kind": "snapshot", "members": [4]},
        "decide_episodes": 3, "confirm_episodes": 3, "candidates": rows,
        "confirmation": [{**rows[1], "mean": -260.0}],
    }  # fmt: skip
    selection_path.write_text(json.dumps(selection))
    results = [
        {"name": name, "kind": kind, "mean_return": mean, "std_return": 20.0, "mean_length": 200.0, "mean_agreement": 0.9,
         "returns": [mean - 20.0, mean + 20.0]}
        for name, kind, mean in [("average", "strategy", -300.0), ("density", "strategy", -280.0),
                                 ("member 4", "member", -350.0), ("last snapshot (4)", "last_snapshot", -350.0)]
    ]  # fmt: skip
    evaluation = {"env": {"id": "Pendulum-v1"}, "episodes": 5, "results": results}
    (run / "eval.json").write_text(json.dumps(evaluation))
    return run


def test_report_writes_every_plot_and_a_markdown_page(env_bundles, tmp_path: Path, capsys) -> None:
    run = make_run_dir(tmp_path, env_bundles["pendulum"])
    out = tmp_path / "report"
    assert main(["report", str(run), "--out", str(out)]) == 0
    for name in PLOTS:
        path = out / name
        assert path.is_file() and path.stat().st_size > 10_000, name
        with Image.open(path) as image:
            assert image.format == "PNG"
            assert image.size == (
                int(plots.FIGSIZE[0] * plots.DPI),
                int(plots.FIGSIZE[1] * plots.DPI),
            )
    page = (out / "report.md").read_text()
    assert all(f"]({name})" in page for name in PLOTS)
    assert "Skipped" not in page and "selected members: [2, 3, 4]" in page
    assert "run: sac on Pendulum-v1" in page
    assert "| density | -280.00 ± 20.00 | -300.00 |" in page  # mean ± std, then the worst episode
    assert "wrote" in capsys.readouterr().out


def test_missing_pieces_skip_only_their_plots(env_bundles, tmp_path: Path) -> None:
    run = make_run_dir(tmp_path, env_bundles["pendulum"])
    (run / "eval.json").unlink()
    (run / "progress.csv").unlink()
    shutil.rmtree(run / "bundle")
    assert main(["report", str(run)]) == 0
    out = run / "report"
    written = {p.name for p in out.glob("*.png")}
    assert written == {"lr_schedule.png"}  # drawn from config.json with Eq. 1
    page = (out / "report.md").read_text()
    for name in ("training_curve.png", "kl_heatmap.png", "selection_weights.png", "evaluation.png"):
        assert f"- {name}:" in page


def test_report_on_a_missing_run_dir_is_exit_2(tmp_path: Path, capsys) -> None:
    assert main(["report", str(tmp_path / "nope")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_the_drawn_schedule_follows_eq_1(env_bundles, tmp_path: Path) -> None:
    t, lr = _eq1_schedule(load_run(make_run_dir(tmp_path, env_bundles["pendulum"])))
    c = 2000
    assert t[0] == 1 and t[-1] == TOTAL and {1, 2000, 2001, 10_000} <= set(t.astype(int))
    expected = LR_MAX / 2 * (np.cos(np.pi * ((t - 1) % c) / c) + 1)
    np.testing.assert_allclose(lr, expected)
    assert lr[list(t).index(2001)] == pytest.approx(LR_MAX)  # the restart of cycle 2


def test_chosen_members_at_weight_zero_stay_visible_and_labelled() -> None:
    # m = 2 and the QP's weight all on member 2: member 1 is chosen at weight 0.
    bars = plots.weight_bars([0.0, 0.0, 1.0], ["0", "1", "2"], [False, True, True])
    assert [b.text for b in bars] == ["0.000", "0 (chosen)", "1.000"]
    assert bars[0].height == 0.0 and bars[1].height > 0.0 and bars[2].height == 1.0
    assert [b.zero for b in bars] == [False, True, False]
    assert [b.weight for b in bars] == [0.0, 0.0, 1.0]  # the drawn stub is not the weight


def test_report_lists_a_weight_zero_member_as_chosen(env_bundles, tmp_path: Path) -> None:
    run = make_run_dir(tmp_path, env_bundles["pendulum"])
    manifest_path = run / "bundle" / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    manifest["selection"]["selector"] = "qp"
    for member in manifest["members"]:  # the QP's weight all on member 4, 2 and 3 by rank
        member["weight"] = 1.0 if member["index"] == 4 else 0.0
    manifest_path.write_text(json.dumps(manifest))
    selection_path = run / "bundle" / "selection.json"
    selection = json.loads(selection_path.read_text())
    selection["w"] = [m["weight"] for m in manifest["members"]]
    selection_path.write_text(json.dumps(selection))
    out = tmp_path / "report"
    assert main(["report", str(run), "--out", str(out)]) == 0
    assert (out / "selection_weights.png").stat().st_size > 10_000
    page = (out / "report.md").read_text()
    assert "weight 0: filled by rank" in page
    assert "the QP put all its weight on 1 of the m = 3 chosen members (4)" in page
