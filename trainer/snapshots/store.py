"""The run directory (layout in ``seerl/rundir.py``): snapshots written atomically, read back.

A snapshot directory is written under a temporary name and renamed into place, so a crash never
leaves a half snapshot; a temporary left by a crash is ignored (and cleaned up on resume). What only
resume needs (replay buffer, reservoir state) is kept in the latest snapshot alone, to bound the
run dir's size; ``transitions.npz`` is a hard link to the latest reservoir.
"""

from __future__ import annotations

import base64
import json
import os
import random
import shutil
import tempfile
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch

from seerl.rundir import (
    CONFIG_FILE,
    MODEL,
    NORMALIZATION,
    RECORD,
    SNAPSHOTS,
    TRANSITIONS,
    snapshot_dir,
)
from trainer.config import TrainConfig
from trainer.learners.registry import get_algo
from trainer.reservoir import Reservoir, load_transitions_file
from trainer.types import Transitions

# The public layout (config.json, snapshots/cycle-i/{model.zip,snapshot.json,normalization.json},
# transitions.npz) is defined in seerl.rundir; these files only resume reads.
RNG = "rng.json"
REPLAY = "replay_buffer.npz"  # filled part of the replay buffer, latest snapshot only
RESERVOIR = "reservoir.npz"  # latest snapshot only
RESUME_ONLY = (REPLAY, RESERVOIR)


def load_config(run_dir: str | os.PathLike) -> TrainConfig:
    """The TrainConfig a run was started with."""
    root = Path(run_dir)
    path = root / CONFIG_FILE
    if not root.exists():
        raise FileNotFoundError(f"run directory {root} does not exist")
    if not path.is_file():
        hint = ""
        if (root / "manifest.json").is_file():
            hint = "; it is a bundle: pass the run directory that `seerl train --out` wrote"
        raise FileNotFoundError(f"{path}: not a SEERL run directory (no {CONFIG_FILE}){hint}")
    return TrainConfig.from_json(json.loads(path.read_text()))


def list_snapshots(run_dir: str | os.PathLike) -> list[dict]:
    """The snapshot.json records of every complete snapshot, sorted by cycle."""
    root = Path(run_dir) / SNAPSHOTS
    records = []
    for path in root.glob("cycle-*") if root.is_dir() else []:
        record_file = path / RECORD
        if path.name.startswith(".") or not record_file.is_file():
            continue
        records.append(json.loads(record_file.read_text()))
    return sorted(records, key=lambda r: int(r["cycle"]))


def snapshot_algo(config: TrainConfig, record: dict) -> str:
    """The learner of one snapshot: its own ``algo`` (a mixed run, B2) or the run's."""
    return str(record.get("algo") or config.algo)


def load_snapshot_model(run_dir: str | os.PathLike, cycle: int, *, env: Any = None):
    """(SB3 model, normalisation {"mean", "var", "clip_obs", "epsilon"} or None) of a snapshot.

    The model is loaded with the snapshot's own learner class (``snapshot_algo``).
    """
    config = load_config(run_dir)
    path = snapshot_dir(run_dir, cycle)
    if not (path / MODEL).is_file():
        raise FileNotFoundError(f"{path}: no snapshot of cycle {cycle}")
    record = json.loads((path / RECORD).read_text()) if (path / RECORD).is_file() else {}
    model = get_algo(snapshot_algo(config, record)).cls.load(path / MODEL, env=env, device="cpu")
    norm = None
    if (path / NORMALIZATION).is_file():
        norm = json.loads((path / NORMALIZATION).read_text())
    return model, norm


def load_transitions(run_dir: str | os.PathLike) -> Transitions:
    """The reservoir sample of the whole run (raw observations)."""
    return load_transitions_file(Path(run_dir) / TRANSITIONS)


# --- writing ---------------------------------------------------------------------------------


def rng_state() -> dict:
    """Python, NumPy and torch generator states as JSON."""
    # the legacy tuple form (the default): ("MT19937", keys, pos, has_gauss, cached_gaussian)
    np_state = cast(tuple[Any, ...], np.random.get_state())
    return {
        "python": base64.b64encode(json.dumps(random.getstate()).encode()).decode(),
        "numpy": [np_state[0], np_state[1].tolist(), *map(float, np_state[2:])],
        "torch": base64.b64encode(torch.get_rng_state().numpy().tobytes()).decode(),
    }


def restore_rng(state: dict) -> None:
    py = json.loads(base64.b64decode(state["python"]))
    random.setstate((py[0], tuple(py[1]), py[2]))
    kind, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((kind, np.asarray(keys, dtype=np.uint32), int(pos), int(has_gauss), cached))
    raw = np.frombuffer(base64.b64decode(state["torch"]), dtype=np.uint8).copy()
    torch.set_rng_state(torch.from_numpy(raw))


def _write_json(path: Path, obj: Any) -> None:
    with open(path, "w") as fh:
        fh.write(json.dumps(obj, indent=2, allow_nan=False) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def save_snapshot(
    run_dir: Path,
    record: dict,
    model: Any,
    *,
    normalization: dict | None,
    reservoir: Reservoir | None,
    save_replay: bool,
) -> Path:
    """Write snapshot ``record["cycle"]`` atomically, then point transitions.npz at its sample."""
    cycle = int(record["cycle"])
    final = snapshot_dir(run_dir, cycle)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".cycle-{cycle}.tmp-", dir=final.parent))
    try:
        model.save(tmp / MODEL)
        if normalization is not None:
            _write_json(tmp / NORMALIZATION, normalization)
        if save_replay and getattr(model, "replay_buffer", None) is not None:
            save_replay_buffer(model.replay_buffer, tmp / REPLAY)
        if reservoir is not None:
            reservoir.save(tmp / RESERVOIR)
        _write_json(tmp / RNG, rng_state())
        _write_json(tmp / RECORD, record)  # last: its presence marks the snapshot complete
        if final.exists():  # a snapshot of this cycle from an interrupted attempt
            shutil.rmtree(final)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if reservoir is not None:
        _link_transitions(run_dir, final / RESERVOIR)
    for older in list_snapshots(run_dir):
        if int(older["cycle"]) != cycle:
            for name in RESUME_ONLY:
                (snapshot_dir(run_dir, older["cycle"]) / name).unlink(missing_ok=True)
    return final


def save_replay_buffer(buffer: Any, path: Path) -> None:
    """The filled rows of an SB3 replay buffer's arrays (.npz, no pickle).

    SB3's own ``save_replay_buffer`` pickles the whole preallocated buffer (1e6 rows by default)
    at every snapshot; only the rows written so far are needed to resume.
    """
    n = buffer.buffer_size if buffer.full else buffer.pos
    arrays: dict[str, Any] = {
        name: value[:n]
        for name, value in vars(buffer).items()
        if isinstance(value, np.ndarray) and value.ndim >= 1 and len(value) == buffer.buffer_size
    }
    with open(path, "wb") as fh:
        np.savez(fh, pos=np.int64(buffer.pos), full=np.bool_(buffer.full), **arrays)


def load_replay_buffer(buffer: Any, path: Path) -> None:
    """Fill a freshly built replay buffer of the same size from :func:`save_replay_buffer`."""
    with np.load(path, allow_pickle=False) as data:
        for name in data.files:
            if name in ("pos", "full"):
                continue
            target = getattr(buffer, name)
            target[: len(data[name])] = data[name]
        buffer.pos = int(data["pos"])
        buffer.full = bool(data["full"])


def _link_transitions(run_dir: Path, source: Path) -> None:
    target = Path(run_dir) / TRANSITIONS
    tmp = target.with_name(f".{TRANSITIONS}.tmp-{os.getpid()}")
    tmp.unlink(missing_ok=True)
    try:
        os.link(source, tmp)
    except OSError:  # no hard links on this file system
        shutil.copyfile(source, tmp)
    os.replace(tmp, target)


def clean_partial(run_dir: Path) -> None:
    """Remove temporaries a crashed run left behind (never a complete snapshot)."""
    root = Path(run_dir) / SNAPSHOTS
    for path in root.glob(".cycle-*.tmp-*") if root.is_dir() else []:
        shutil.rmtree(path, ignore_errors=True)
