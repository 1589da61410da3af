"""Algorithm 1's training half: one run, M snapshots, the reservoir.

:func:`resolve_config` turns CLI arguments + preset + overrides into a validated
:class:`~trainer.config.TrainConfig` (every bad argument fails here, before anything is written);
:func:`train` runs it (or resumes it) into a run directory, the way its baseline's record says
(``trainer.training.baselines``: SEERL, B1, B2, B3 and the ablation, each with the same budget of T env
steps and M snapshots).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from trainer.config import TrainConfig, TrainRequest
from trainer.reservoir import Reservoir
from trainer.snapshots.measure import check_episode_counts, check_measured_selector
from trainer.snapshots.store import RESERVOIR, clean_partial, list_snapshots, snapshot_dir
from trainer.training.baselines import get_baseline, trained
from trainer.training.learner_config import resolve_learner_config
from trainer.training.learning import SnapshotHook
from trainer.training.mixed import resolve_mixed_config


def resolve_config(request: TrainRequest) -> TrainConfig:
    """RL Zoo's entry of the env (else the project's preset) <- the request's setting layers
    (:meth:`TrainRequest.setting_layers`; :func:`trainer.presets.resolve.resolve_settings`, the
    table of sources lands in config.json), validated into a TrainConfig: every bad argument
    fails here, before anything is written. A B2 request (``baseline="mixed"``) resolves each of
    its ``algos`` on its own (``trainer.training.mixed``).
    """
    check_episode_counts(**request.episodes())
    check_measured_selector(request.selector, request.eval_episodes)
    record = get_baseline(request.baseline)
    if record.train is None:
        raise ValueError(
            f"baseline {request.baseline!r} is not trained here; choose from {list(trained())}"
        )
    if request.algos is not None and not record.several_learners:
        raise ValueError(
            f"--algos only applies with --baseline mixed (B2); got --baseline {request.baseline}"
        )
    if record.several_learners:
        return dataclasses.replace(
            resolve_mixed_config(request),
            eval_episodes=request.eval_episodes,
            decide_episodes=request.decide_episodes,
            confirm_episodes=request.confirm_episodes,
        )
    return resolve_learner_config(request, cyclic_rate=record.cyclic_rate)


def train(
    config: TrainConfig,
    run_dir: str | Path,
    *,
    resume: bool = False,
    on_snapshot: SnapshotHook | None = None,
) -> Path:
    """Train (or, with ``resume``, continue) ``config`` into ``run_dir``; return the run dir.

    ``on_snapshot(record)`` is called after each snapshot is on disk (tests use it to interrupt).
    """
    run_dir = Path(run_dir)
    if not resume:
        run_dir.mkdir(parents=True, exist_ok=True)
        config.save(run_dir)
    clean_partial(run_dir)
    done = list_snapshots(run_dir)
    if len(done) >= config.cycles:
        return run_dir
    last = done[-1] if done else None
    reservoir = (
        Reservoir.load(snapshot_dir(run_dir, last["cycle"]) / RESERVOIR)
        if last
        else Reservoir(config.reservoir_size, config.seed)
    )
    train_rest = get_baseline(config.baseline).train
    if train_rest is None:
        raise ValueError(f"{run_dir}: a {config.baseline} run has no snapshots to train")
    train_rest(config, run_dir, reservoir, done, on_snapshot)
    return run_dir
