"""Algorithm 1's training half: one run of a base learner under Eq. 1, M snapshots, the reservoir.

:func:`resolve_config` turns CLI arguments + preset + overrides into a validated
:class:`~trainer.config.TrainConfig` (every bad argument fails here, before anything is written);
:func:`train` runs it (or resumes it) into a run directory. Baselines (``--baseline``), each with
the same budget of T env steps and M snapshots:

- ``independent`` (B1): M independent learners at the preset's usual schedule (constant, or RL
  Zoo's linear decay from alpha_0), learner k
  trained for cycle k's budget (``c = ceil(T/M)`` steps, so the sample cost matches SEERL's) from
  its own seed :func:`trainer.seeds.member_seed` (``SeedSequence(seed).spawn(M)``: two run seeds
  never share a member); its final model is snapshot k, whose record keeps that seed. The loop of
  members, shared with B2, is :func:`trainer.members.train_members`.
- ``random-perturbation`` (B3, the paper's): one learner at the constant rate alpha_0; at the
  start of every interval of c steps but the first its parameters get Gaussian noise scaled per
  tensor (:func:`trainer.perturbation.perturb_learner`, ``perturb_scale``); a snapshot at each
  interval's end, whose record keeps the perturbation that opened it.
- ``cyclic-gradient-noise`` (ablation): the cyclic run of Eq. 1 with
  :class:`~trainer.perturbation.GradientPerturbation` (random gradients at each cycle start).
- ``mixed`` (B2): several learners in one run, each of cycle k's budget, in :mod:`trainer.mixed`.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from stable_baselines3.common.logger import Logger

from seerl.envspec import make_env
from trainer.callbacks import SeerlCallback, recent_return
from trainer.config import BASELINES, CYCLIC_BASELINES, TrainConfig
from trainer.cycle_checks import check_cycle_fits
from trainer.envs import (
    build_vec_env,
    default_env_spec,
    env_family,
    find_vec_normalize,
    normalization_state,
    restore_normalization,
)
from trainer.evaluation import check_episode_counts, episode_defaults, format_measure, measure_model
from trainer.learners import check_algo_fits, get_algo, sb3_kwargs
from trainer.logs import STEP_COLUMN, make_logger
from trainer.perturbation import GradientPerturbation, check_perturbation_settings, perturb_learner
from trainer.presets import Layer, resolve_settings, split_settings
from trainer.reservoir import Reservoir
from trainer.run import (
    MODEL,
    NORMALIZATION,
    REPLAY,
    RESERVOIR,
    RNG,
    clean_partial,
    list_snapshots,
    load_replay_buffer,
    restore_rng,
    save_snapshot,
    snapshot_dir,
)
from trainer.schedule import ConstantRate, CyclicSchedule, cycle_length
from trainer.seeds import check_run_seed, perturbation_seed

SnapshotHook = Callable[[dict], None]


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
    (:func:`trainer.presets.resolve_settings`; the table of sources lands in config.json).

    ``cycles`` None: 5; ``members`` None: min(3, cycles). ``baseline="mixed"`` (B2) takes its
    learners from ``algos`` (``trainer.mixed``), and its cycles are the members of ``algos``.
    ``eval_episodes``, ``decide_episodes``, ``confirm_episodes``: episodes that measure each
    snapshot, decide between candidates and confirm the winner (None: the env family's
    defaults, ``trainer.evaluation``; 0: none).
    """
    check_episode_counts(
        eval_episodes=eval_episodes,
        decide_episodes=decide_episodes,
        confirm_episodes=confirm_episodes,
    )
    episodes: dict[str, Any] = {
        "eval_episodes": eval_episodes,
        "decide_episodes": decide_episodes,
        "confirm_episodes": confirm_episodes,
    }
    if baseline == "mixed" or algos is not None:
        from trainer.mixed import resolve_mixed_config
        from trainer.presets import merge

        merged = dict(settings or {})
        for _source, layer in layers:  # --config then --set: each member resolves its own sources
            merged = merge(merged, layer)
        mixed = resolve_mixed_config(
            env_id, algos, timesteps, algo=algo, baseline=baseline, cycles=cycles,
            alpha0=alpha0, members=members, seed=seed, n_envs=n_envs, selector=selector,
            settings=merged, tensorboard=tensorboard, progress_bar=progress_bar,
        )  # fmt: skip
        return dataclasses.replace(mixed, **episodes)
    cycles = 5 if cycles is None else cycles
    members = min(3, cycles) if members is None else members
    spec = get_algo(algo)
    if timesteps < 1:
        raise ValueError(f"--timesteps must be >= 1, got {timesteps}")
    if cycles < 1 or cycles > timesteps:
        raise ValueError(f"--cycles must be in [1, timesteps={timesteps}], got {cycles}")
    if members < 1 or members > cycles:
        raise ValueError(f"--members must be in [1, cycles={cycles}], got {members}")
    if baseline not in BASELINES:
        raise ValueError(f"unknown baseline {baseline!r}; choose from {list(BASELINES)}")
    check_run_seed(seed)
    if tensorboard:
        try:
            import tensorboard as _  # noqa: F401
        except ImportError as exc:
            raise ValueError("--tensorboard needs the tensorboard package") from exc
    family = env_family(env_id)
    given = [("settings", settings)] if settings else []
    explicit: list[tuple[str, dict[str, Any]]] = [
        ("--alpha0", {"alpha0": alpha0}),
        ("--n-envs", {"n_envs": n_envs}),
    ]
    explicit = [layer for layer in explicit if None not in layer[1].values()]
    cyclic = baseline in CYCLIC_BASELINES  # Eq. 1's rate: alpha0 by the rule of trainer.presets
    resolved = resolve_settings(
        env_id, spec.name, family, [*given, *layers, *explicit], cyclic=cyclic
    )
    fields, hyper = split_settings(resolved.values)
    frame_stack = fields.pop("frame_stack", None)
    n_envs = int(fields.pop("n_envs"))  # every preset has one: config.n_envs is never None
    config = TrainConfig(
        env_id=env_id,
        algo=spec.name,
        timesteps=int(timesteps),
        cycles=int(cycles),
        alpha0=float(fields.pop("alpha0")),
        members=int(members),
        seed=int(seed),
        n_envs=n_envs,
        baseline=baseline,
        selector=selector,
        **episodes,
        env=default_env_spec(env_id, family, frame_stack=frame_stack),
        family=family,
        hyperparameters=hyper,
        tensorboard=tensorboard,
        progress_bar=progress_bar,
        resolved_settings=resolved.table(),
        **fields,
    )
    if n_envs < 1:
        raise ValueError(f"--n-envs must be >= 1, got {n_envs}")
    env = make_env(config.env)
    try:
        check_algo_fits(spec.name, env.action_space)
    finally:
        env.close()
    check_cycle_fits(config)
    check_perturbation_settings(scale=config.perturb_scale, updates=config.perturb_updates)
    return config


def cycle_ends(config: TrainConfig) -> list[int]:
    """Env step at which each cycle i = 1..M ends: i * c, the last one T."""
    c = cycle_length(config.timesteps, config.cycles)
    return [i * c for i in range(1, config.cycles)] + [config.timesteps]


def _new_model(config: TrainConfig, venv, learning_rate, seed: int, *, usual: bool = False):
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


def _logger(
    config: TrainConfig, run_dir: Path, resume_from: int | None, *, offset: int = 0
) -> Logger:
    base = make_logger(run_dir, resume_from=resume_from, tensorboard=config.tensorboard)
    if not offset:
        return base  # SB3's own record(): the learner calls it several times per update
    logger = OffsetLogger(folder=base.dir, output_formats=base.output_formats)
    logger.offset = offset
    return logger


def _build_env(config: TrainConfig, reservoir: Reservoir, seed: int):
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
    if config.baseline in ("independent", "mixed"):
        # one loop of independent members; imported here as both modules build on this one
        from trainer.members import independent_member, train_members
        from trainer.mixed import mixed_member

        member = independent_member if config.baseline == "independent" else mixed_member
        train_members(config, run_dir, reservoir, len(done) + 1, on_snapshot, member)
    else:
        _train_cyclic(config, run_dir, reservoir, last, on_snapshot)
    return run_dir


def _snapshot(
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


def _train_cyclic(config, run_dir, reservoir, last, on_snapshot) -> None:
    """SEERL (Eq. 1), and the one-learner baselines: B3 (constant rate) and its cyclic ablation."""
    spec = get_algo(config.algo)
    b3 = config.baseline == "random-perturbation"
    cyclic = None if b3 else CyclicSchedule(config.alpha0, config.timesteps, config.cycles)
    schedule = ConstantRate(config.alpha0) if cyclic is None else cyclic
    start_cycle = 1 if last is None else int(last["cycle"]) + 1
    venv = _build_env(config, reservoir, seed=config.seed + 1000 * (start_cycle - 1))
    if last is None:
        model = _new_model(config, venv, schedule, config.seed)
        step = 0
    else:
        path = snapshot_dir(run_dir, last["cycle"])
        model = spec.cls.load(
            path / MODEL,
            env=venv,
            device="cpu",
            custom_objects={"learning_rate": schedule, "lr_schedule": schedule},
        )
        if (path / REPLAY).is_file():
            load_replay_buffer(model.replay_buffer, path / REPLAY)
        vn = find_vec_normalize(venv)
        if vn is not None:
            restore_normalization(vn, json.loads((path / NORMALIZATION).read_text()))
        restore_rng(json.loads((path / RNG).read_text()))
        # The saved last observation belongs to envs that are gone: start fresh episodes.
        model._last_obs = None
        model._last_original_obs = None
        step = int(model.num_timesteps)
    model.set_logger(_logger(config, run_dir, resume_from=step if last else None))
    perturbation = (
        GradientPerturbation(model, config.perturb_updates)
        if config.baseline == "cyclic-gradient-noise"
        else None
    )

    def perturb(interval: int, t: int) -> dict | None:
        """B3: noise at the start of ``interval`` (never the first); its record, else None."""
        if not b3 or interval < 2 or interval > config.cycles:
            return None
        seed = perturbation_seed(config.seed, interval)
        done = perturb_learner(
            model, interval=interval, step=t, scale=config.perturb_scale, seed=seed
        )
        return done.to_json()

    # A resumed B3 run reopens interval start_cycle from snapshot start_cycle - 1, which was saved
    # before that perturbation: the same seeded noise on the same parameters as without the stop.
    opened_by = perturb(start_cycle, step)

    def on_cycle_end(cycle: int, t: int) -> None:
        nonlocal opened_by
        record = {
            "index": cycle - 1,
            "cycle": cycle,
            "step": int(t),
            "train_return": recent_return(model),
            "lr": schedule(1.0),
            "baseline": config.baseline,
            "seed": config.seed,
        }
        if b3:
            record["perturbation"] = opened_by  # the noise that opened this interval (None: 1st)
        if perturbation is not None:  # ablation: this cycle's optimizer steps with random grads
            record["noisy_updates"] = perturbation.take_perturbed()
        _snapshot(
            run_dir, model, venv, reservoir, record, on_snapshot,
            save_replay=spec.off_policy, config=config, algo=spec.name,
        )  # fmt: skip
        opened_by = perturb(cycle + 1, t)  # the next interval starts now

    callback = SeerlCallback(
        cycle_ends=cycle_ends(config),
        next_cycle=start_cycle,
        on_cycle_end=on_cycle_end,
        schedule=cyclic,
        logs_per_cycle=config.logs_per_cycle,
        target_kl=config.hyperparameters.get("target_kl", 0.01)
        if spec.cycles_trust_region and not b3
        else None,
        perturbation=perturbation,
        progress_bar=config.progress_bar,
        total=config.timesteps,
    )
    try:
        model.learn(
            total_timesteps=config.timesteps - step,
            callback=callback,
            log_interval=None,
            reset_num_timesteps=last is None,
        )
    finally:
        venv.close()
        model.logger.close()
