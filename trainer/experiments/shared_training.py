"""One training, two protocols: a grid run that differs from a finished one only in what it does
after training (selection, measurement, decision) takes that run's snapshots instead of training
again.

Sound because a measurement never changes what it measures (``seerl.random_streams``): a run that
plays N greedy games per snapshot trains bit for bit the same snapshots as one that plays none
(``tests/trainer/test_measurement_isolation.py``). So ``seerl-paper`` beside ``seerl`` in a grid
costs a selection, not a second 100k-step training. The derived run directory is the one its own
config would have trained: the same snapshot files (hard links, so no copy and no extra disk),
the sampled transitions and progress, its own ``config.json``, and no measured returns where its
protocol measures nothing (``eval_episodes = 0``). ``shared_training.json`` names the run it came
from and both configs' training part, which must be equal.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from seerl.atomic import scratch_dir, write_json_atomic
from seerl.rundir import CONFIG_FILE, PROGRESS, RECORD, SNAPSHOTS, TRANSITIONS
from trainer.config import TrainConfig

MARKER = "shared_training.json"
# TrainConfig keys read only after training: the selection, the measurement (played on its own
# random streams) and the decision. Everything else shapes the snapshots.
AFTER_TRAINING = frozenset(
    {"members", "selector", "eval_episodes", "decide_episodes", "confirm_episodes", "rank_by",
     "epsilon", "progress_bar"}
)  # fmt: skip


def training_part(config: dict) -> dict:
    """The config's keys that shape the snapshots."""
    return {k: v for k, v in config.items() if k not in AFTER_TRAINING}


def can_share(source: dict, target: dict) -> bool:
    """Whether ``target``'s run may take ``source``'s snapshots: the same training, and a
    measurement that is either the same or none (a measured return cannot be made up)."""
    same_measure = target.get("eval_episodes") in (0, source.get("eval_episodes"))
    return same_measure and training_part(source) == training_part(target)


def _link_tree(source: Path, target: Path) -> None:
    """``target`` as a copy of ``source`` whose files are hard links (a copy where links fail)."""
    shutil.copytree(source, target, copy_function=_link_or_copy)


def _link_or_copy(src: str, dst: str) -> None:
    try:
        os.link(src, dst)
    except OSError:  # another file system: copy instead
        shutil.copy2(src, dst)


def derive_run(source: Path, target: Path, config: TrainConfig) -> None:
    """Write run directory ``target`` for ``config`` from the finished run ``source``.

    Raises ValueError when the two configs do not train the same snapshots. ``target`` appears
    whole or not at all (built in a scratch directory, then renamed).
    """
    source, target = Path(source), Path(target)
    source_config = json.loads((source / CONFIG_FILE).read_text())
    ours = config.to_json()
    if not can_share(source_config, ours):
        differ = sorted(
            k
            for k in set(training_part(source_config)) | set(training_part(ours))
            if source_config.get(k) != ours.get(k)
        )
        raise ValueError(
            f"{target.name} cannot share {source.name}'s training: their configs differ in "
            f"{differ or ['eval_episodes']}"
        )
    tmp = scratch_dir(target.parent, f".{target.name}.derive-")
    try:
        _link_tree(source / SNAPSHOTS, tmp / SNAPSHOTS)
        if ours.get("eval_episodes") == 0:
            for record_path in (tmp / SNAPSHOTS).glob(f"*/{RECORD}"):
                record = json.loads(record_path.read_text())
                record.pop("eval", None)  # this protocol measured nothing
                record_path.unlink()  # a link to the source's record: write a file of our own
                write_json_atomic(record_path, record, allow_nan=True)
        for name in (TRANSITIONS, PROGRESS):
            if (source / name).is_file():
                _link_or_copy(str(source / name), str(tmp / name))
        config.save(tmp)
        write_json_atomic(
            tmp / MARKER,
            {"from": source.name, "training": training_part(ours)},
            allow_nan=True,
        )
        if target.exists():
            shutil.rmtree(target)
        os.replace(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
