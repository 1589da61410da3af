"""The run directory: its layout (one definition) and a typed reader of what training wrote.

Layout (docs/architecture.md "The run directory")::

    RUN_DIR/
      config.json                          the resolved TrainConfig
      progress.csv                         SB3's CSV logger
      snapshots/cycle-{i}/model.zip        the learner's SB3 state at the end of cycle i
      snapshots/cycle-{i}/snapshot.json    index, cycle, step, train_return, lr, baseline, seed, ...
      snapshots/cycle-{i}/normalization.json   VecNormalize statistics (when used)
      transitions.npz                      the reservoir sample over the whole run
      bundle/                              the exported bundle (seerl.bundle format)

The trainer writes it (trainer/snapshots/store.py, with these constants); selection, export and
``seerl report`` read it. This reader is plain JSON/CSV: no SB3, no torch.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

CONFIG_FILE = "config.json"
PROGRESS = "progress.csv"
SNAPSHOTS = "snapshots"
MODEL = "model.zip"
RECORD = "snapshot.json"
NORMALIZATION = "normalization.json"
TRANSITIONS = "transitions.npz"
BUNDLE = "bundle"
SELECTION = "selection.json"  # in bundle/ (seerl.bundle.SELECTION)
MANIFEST = "manifest.json"  # in bundle/ (seerl.bundle.MANIFEST)


def snapshot_dir(run_dir: str | os.PathLike, cycle: int) -> Path:
    """``RUN_DIR/snapshots/cycle-{cycle}``."""
    return Path(run_dir) / SNAPSHOTS / f"cycle-{int(cycle)}"


def read_json(path: Path) -> Any | None:
    """The JSON in ``path``; None when there is no such file, a clear error when it is not JSON."""
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from exc


def read_progress(path: Path) -> dict[str, np.ndarray] | None:
    """SB3's progress.csv as column -> float array (blank cells are NaN); None when absent/empty."""
    if not path.is_file():
        return None

    def number(cell: str | None) -> float:
        try:
            return float(cell) if cell not in (None, "") else math.nan
        except ValueError:
            return math.nan

    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return None
    return {col: np.array([number(r.get(col)) for r in rows]) for col in rows[0]}


@dataclass(frozen=True)
class RunDir:
    """A run directory read back: each piece is read on first use, None (or empty) when absent."""

    path: Path

    def __init__(self, path: str | os.PathLike) -> None:
        root = Path(path)
        if not root.is_dir():
            raise FileNotFoundError(f"run directory {root} does not exist")
        object.__setattr__(self, "path", root)

    @cached_property
    def config(self) -> dict | None:
        """config.json (the resolved TrainConfig as a dict)."""
        return read_json(self.path / CONFIG_FILE)

    @cached_property
    def snapshots(self) -> list[dict]:
        """snapshot.json of every complete snapshot, sorted by cycle (temporaries skipped)."""
        root = self.path / SNAPSHOTS
        records = []
        for directory in root.glob("cycle-*") if root.is_dir() else []:
            record = read_json(directory / RECORD)
            if not directory.name.startswith(".") and isinstance(record, dict):
                records.append(record)
        return sorted(records, key=lambda r: (int(r["cycle"]), int(r.get("index", 0))))

    @cached_property
    def progress(self) -> dict[str, np.ndarray] | None:
        """progress.csv, column -> float array."""
        return read_progress(self.path / PROGRESS)

    @property
    def bundle(self) -> Path | None:
        """``RUN_DIR/bundle`` when export wrote it."""
        path = self.path / BUNDLE
        return path if path.is_dir() else None

    @cached_property
    def selection(self) -> dict | None:
        """The bundle's selection.json (trainer.selection.objective.SelectionResult.to_json)."""
        return read_json(self.bundle / SELECTION) if self.bundle is not None else None

    @cached_property
    def manifest(self) -> dict | None:
        """The bundle's manifest.json."""
        return read_json(self.bundle / MANIFEST) if self.bundle is not None else None


def measured_return(record: Mapping[str, Any]) -> float | None:
    """The mean of a snapshot's measured episode returns (snapshot.json ``eval``: greedy
    episodes played when it was written), or None when it was not measured."""
    measured = record.get("eval")
    if not isinstance(measured, Mapping) or not measured.get("returns"):
        return None
    returns = [float(r) for r in measured["returns"]]
    return sum(returns) / len(returns)
