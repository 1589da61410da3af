"""What every training loop of the trainer builds on: one learner's model, env, logger and
snapshot writer, and the env steps at which cycles end.

``trainer.training.train`` (SEERL and the one-learner baselines) and ``trainer.training.members`` (B1 and B2's
independent members) both train through these, so a snapshot is measured and written one way.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

from stable_baselines3.common.logger import Logger

from trainer.config import TrainConfig
from trainer.envs import build_vec_env, find_vec_normalize, normalization_state
from trainer.learners.record import sb3_kwargs
from trainer.learners.registry import get_algo
from trainer.logs import STEP_COLUMN, make_logger
from trainer.reservoir import Reservoir
from trainer.schedule import cycle_length
from trainer.snapshots.measure import episode_defaults, format_measure, measure_model
from trainer.snapshots.store import save_snapshot

SnapshotHook = Callable[[dict], None]


def cycle_ends(config: TrainConfig) -> list[int]:
    """Env step at which each cycle i = 1..M ends: i * c, the last one T."""
    c = cycle_length(config.timesteps, config.cycles)
    return [i * c for i in range(1, config.cycles)] + [config.timesteps]


def new_model(config: TrainConfig, venv, learning_rate, seed: int, *, usual: bool = False):
    """``usual``: the learner's own schedules (plain/B1) for clip_range & co., else constant."""
    spec = get_algo(config.algo)
    noise = {
        "action_noise_sigma": config.action_noise_sigma,
        "action_noise_type": config.action_noise_type,
    }
    kwargs = sb3_kwargs(
        {**config.hyperparameters, **noise},
        algo=spec.name,
        action_space=venv.action_space,
        usual_schedules=usual,
    )
    return spec.cls(
        config.policy,
        venv,
        learning_rate=learning_rate,
        seed=seed,
        device="cpu",
        verbose=0,
        **kwargs,
    )


class OffsetLogger(Logger):
    """SB3 logger whose env-step column counts from ``offset`` (B1's runs share one axis)."""

    offset = 0

    def record(self, key, value, exclude=None) -> None:
        if key == STEP_COLUMN:
            value = value + self.offset
        super().record(key, value, exclude)


def run_logger(
    config: TrainConfig, run_dir: Path, resume_from: int | None, *, offset: int = 0
) -> Logger:
    base = make_logger(run_dir, resume_from=resume_from, tensorboard=config.tensorboard)
    if not offset:
        return base  # SB3's own record(): the learner calls it several times per update
    logger = OffsetLogger(folder=base.dir, output_formats=base.output_formats)
    logger.offset = offset
    return logger


def build_env(config: TrainConfig, reservoir: Reservoir, seed: int):
    assert config.n_envs is not None  # resolved from the preset when the config was built
    return build_vec_env(
        config.env,
        n_envs=config.n_envs,
        seed=seed,
        reservoir=reservoir,
        clip_reward=config.clip_reward,
        normalize=config.normalize,
        normalize_reward=config.normalize_reward,
        gamma=float(config.hyperparameters.get("gamma", 0.99)),
    )


def write_snapshot(
    run_dir,
    model,
    venv,
    reservoir,
    record,
    on_snapshot,
    *,
    save_replay: bool,
    config: TrainConfig,
    algo: str,
) -> None:
    """Measure the snapshot's greedy return (``config.eval_episodes``), then write it."""
    vn = find_vec_normalize(venv)
    normalization = normalization_state(vn) if vn is not None else None
    episodes = config.eval_episodes
    if episodes is None:
        episodes = episode_defaults(config.family).measure
    if episodes > 0:
        record["eval"] = measure_model(model, algo, config.env, normalization, episodes=episodes)
        if config.progress_bar:
            from tqdm import tqdm

            tqdm.write(format_measure(record, record["eval"]), file=sys.stderr)
    save_snapshot(
        run_dir,
        record,
        model,
        normalization=normalization,
        reservoir=reservoir,
        save_replay=save_replay,
    )
    if on_snapshot is not None:
        on_snapshot(record)
