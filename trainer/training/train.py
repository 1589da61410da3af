"""Algorithm 1's training half: one run, M snapshots, the reservoir.

:func:`resolve_config` turns CLI arguments + preset + overrides into a validated
:class:`~trainer.config.TrainConfig` (every bad argument fails here, before anything is written);
:func:`train` runs it (or resumes it) into a run directory, the way its baseline's record says
(``trainer.training.baselines``: SEERL, B1, B2, B3 and the ablation, each with the same budget of T env
steps and M snapshots).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from trainer.config import TrainConfig
from trainer.presets.resolve import Layer, merge
from trainer.reservoir import Reservoir
from trainer.snapshots.measure import check_episode_counts, check_measured_selector
from trainer.snapshots.store import RESERVOIR, clean_partial, list_snapshots, snapshot_dir
from trainer.training.baselines import get_baseline, trained
from trainer.training.learner_config import resolve_learner_config
from trainer.training.learning import SnapshotHook
from trainer.training.mixed import resolve_mixed_config


def resolve_config(
    env_id: str,
    algo: str,
    timesteps: int,
    *,
    cycles: int | None = None,
    alpha0: float | None = None,
    members: int | None = None,
    seed: int = 0,
    n_envs: int | None = None,
    baseline: str = "none",
    selector: str = "eval-return",
    eval_episodes: int | None = None,
    decide_episodes: int | None = None,
    confirm_episodes: int | None = None,
    settings: dict | None = None,
    layers: Sequence[Layer] = (),
    tensorboard: bool = False,
    progress_bar: bool = True,
    algos: str | None = None,
) -> TrainConfig:
    """RL Zoo's entry of ``env_id`` (else the project's preset) <- ``settings`` <- ``layers``
    (``[("--config F", {...}), ("--set", {...})]``) <- ``alpha0`` / ``n_envs``
    (:func:`trainer.presets.resolve.resolve_settings`; the table of sources lands in config.json).

    ``cycles`` None: 5; ``members`` None: min(3, cycles). ``baseline="mixed"`` (B2) takes its
    learners from ``algos`` (``trainer.training.mixed``), and its cycles are the members of ``algos``.
    ``eval_episodes``, ``decide_episodes``, ``confirm_episodes``: episodes that measure each
    snapshot, decide between candidates and confirm the winner (None: the env family's
    defaults, ``trainer.snapshots.measure``; 0: none).
    """
    check_episode_counts(
        eval_episodes=eval_episodes,
        decide_episodes=decide_episodes,
        confirm_episodes=confirm_episodes,
    )
    check_measured_selector(selector, eval_episodes)
    episodes: dict[str, Any] = {
        "eval_episodes": eval_episodes,
        "decide_episodes": decide_episodes,
        "confirm_episodes": confirm_episodes,
    }
    record = get_baseline(baseline)
    if record.train is None:
        raise ValueError(
            f"baseline {baseline!r} is not trained here; choose from {list(trained())}"
        )
    if algos is not None and not record.several_learners:
        raise ValueError(
            f"--algos only applies with --baseline mixed (B2); got --baseline {baseline}"
        )
    if record.several_learners:
        merged = dict(settings or {})
        for _source, layer in layers:  # --config then --set: each member resolves its own sources
            merged = merge(merged, layer)
        mixed = resolve_mixed_config(
            env_id, algos, timesteps, algo=algo, cycles=cycles,
            alpha0=alpha0, members=members, seed=seed, n_envs=n_envs, selector=selector,
            settings=merged, tensorboard=tensorboard, progress_bar=progress_bar,
        )  # fmt: skip
        return dataclasses.replace(mixed, **episodes)
    return resolve_learner_config(
        env_id, algo, timesteps, cycles=cycles, alpha0=alpha0, members=members, seed=seed,
        n_envs=n_envs, baseline=baseline, cyclic_rate=record.cyclic_rate, selector=selector,
        settings=settings, layers=layers,
        tensorboard=tensorboard, progress_bar=progress_bar, episodes=episodes,
    )  # fmt: skip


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
