"""Baselines are records (``trainer.training.baselines``): training, the recorded schedule, the manifest's
fields and the CLI's choices all come from the record, so a record added alone is trained,
exported and offered; no module compares baseline names."""

from __future__ import annotations

import ast
import dataclasses
import json
from pathlib import Path

import pytest

from tests.trainer.helpers import tiny_settings
from trainer.cli.train import build_parser
from trainer.config import IMPORTED, SEERL, TrainRequest
from trainer.selection.select import select_and_export
from trainer.snapshots.store import list_snapshots
from trainer.training import baselines
from trainer.training.baselines import BASELINES, Baseline, get_baseline, trained
from trainer.training.train import resolve_config, train

ROOT = Path(__file__).resolve().parents[2]


def test_every_record_is_complete_and_only_imports_are_not_trained():
    assert trained() == tuple(n for n in BASELINES if n != IMPORTED)
    for name, record in BASELINES.items():
        assert record.name == name and record.summary
        assert record.schedule in (None, "cyclic_cosine", "constant")
    assert get_baseline(SEERL).cyclic_rate and get_baseline(SEERL).schedule == "cyclic_cosine"
    with pytest.raises(ValueError, match=r"unknown baseline 'b9'; choose from \['none', "):
        get_baseline("b9")
    with pytest.raises(ValueError, match="baseline 'imported' is not trained here"):
        resolve_config(TrainRequest("CartPole-v1", "a2c", 64, baseline=IMPORTED))


def test_a_record_added_alone_is_offered_trained_and_exported(tmp_path, monkeypatch):
    """A constant-rate SEERL variant: the one-learner training without Eq. 1's cycles."""
    record = Baseline(
        name="constant-rate",
        summary="one learner at the constant rate alpha_0, a snapshot per interval",
        train=baselines._one_learner(cyclic_rate=False),
        schedule="constant",
    )
    monkeypatch.setitem(BASELINES, record.name, record)
    parser = build_parser("train")
    (action,) = [a for a in parser._actions if a.dest == "baseline"]
    assert "constant-rate" in action.choices
    assert "constant-rate = one learner at the constant rate alpha_0" in action.help

    config = resolve_config(TrainRequest(
        "CartPole-v1", "a2c", 256, cycles=2, members=1, n_envs=1, baseline="constant-rate",
        settings=tiny_settings("a2c"), progress_bar=False, eval_episodes=1, decide_episodes=0,
        confirm_episodes=0,
    ))  # fmt: skip
    run_dir = train(config, tmp_path / "run")
    records = list_snapshots(run_dir)
    assert [r["cycle"] for r in records] == [1, 2]
    assert [r["baseline"] for r in records] == ["constant-rate"] * 2
    # the rate at each cycle's end: alpha_0 (Eq. 1's cycle would have brought it near 0)
    assert [r["lr"] for r in records] == [pytest.approx(config.alpha0)] * 2
    bundle = Path(select_and_export(run_dir))
    manifest = json.loads((bundle / "manifest.json").read_text())
    assert manifest["schedule"]["type"] == "constant"
    assert manifest["algorithm"]["baseline"] == "constant-rate"


def _names_a_baseline(node: ast.AST) -> bool:
    """``baseline``, ``config.baseline``, ``args.baseline``, ``method.baseline`` ..."""
    return any(
        "baseline" in (n.id if isinstance(n, ast.Name) else n.attr)
        for n in ast.walk(node)
        if isinstance(n, (ast.Name, ast.Attribute))
    )


def _compares_a_baseline_name(tree: ast.AST) -> list[int]:
    """Lines comparing a baseline to a name (``==``, ``in``, ...) instead of asking its record."""
    names = set(BASELINES)
    lines = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Compare):
            operands = [node.left, *node.comparators]
            constants = [
                v
                for part in operands
                for v in (part.elts if isinstance(part, (ast.Tuple, ast.List, ast.Set)) else [part])
                if isinstance(v, ast.Constant) and v.value in names
            ]
            if constants and any(_names_a_baseline(p) for p in operands):
                lines.append(node.lineno)
    return lines


def test_no_module_compares_baseline_names():
    found = {}
    for path in sorted((ROOT / "trainer").rglob("*.py")):
        lines = _compares_a_baseline_name(ast.parse(path.read_text()))
        if lines:
            found[str(path.relative_to(ROOT))] = lines
    assert found == {}
    planted = 'if config.baseline == "mixed":\n    pass\nok = args.baseline in ("none", "b3")\n'
    assert _compares_a_baseline_name(ast.parse(planted)) == [1, 3]  # the check finds them


def test_records_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        get_baseline(SEERL).schedule = "constant"  # type: ignore[misc]
