"""One learner's run config: RL Zoo's entry of an env (else the project's preset) with the
user's settings on top, validated into a :class:`~trainer.config.TrainConfig` before anything is
written (``trainer.training.train.resolve_config`` calls it for every baseline but B2, whose members
``trainer.training.mixed`` resolves with it one by one).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from seerl.envspec import make_env
from trainer.config import SEERL, TrainConfig
from trainer.envs import default_env_spec, env_family
from trainer.learners.registry import check_algo_fits, get_algo
from trainer.presets.resolve import Layer, resolve_settings, split_settings
from trainer.seeds import check_run_seed
from trainer.training.cycle_checks import check_cycle_fits
from trainer.training.perturbation import check_perturbation_settings


def resolve_learner_config(
    env_id: str,
    algo: str,
    timesteps: int,
    *,
    cycles: int | None = None,
    alpha0: float | None = None,
    members: int | None = None,
    seed: int = 0,
    n_envs: int | None = None,
    baseline: str = SEERL,
    cyclic_rate: bool = True,
    selector: str = "eval-return",
    settings: dict | None = None,
    layers: Sequence[Layer] = (),
    tensorboard: bool = False,
    progress_bar: bool = True,
    episodes: dict[str, Any] | None = None,
) -> TrainConfig:
    """The config of one learner's run; the arguments as :func:`trainer.training.train.resolve_config`'s
    (``episodes``: its eval/decide/confirm episode counts, already checked; ``baseline`` a name
    already checked, whose record's ``cyclic_rate`` is given)."""
    episodes = dict(episodes or {})
    cycles = 5 if cycles is None else cycles
    members = min(3, cycles) if members is None else members
    spec = get_algo(algo)
    if timesteps < 1:
        raise ValueError(f"--timesteps must be >= 1, got {timesteps}")
    if cycles < 1 or cycles > timesteps:
        raise ValueError(f"--cycles must be in [1, timesteps={timesteps}], got {cycles}")
    if members < 1 or members > cycles:
        raise ValueError(f"--members must be in [1, cycles={cycles}], got {members}")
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
    # Eq. 1's rate (the baseline's record says): alpha0 by the rule of trainer.presets.resolve
    resolved = resolve_settings(
        env_id, spec.name, family, [*given, *layers, *explicit], cyclic=cyclic_rate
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
