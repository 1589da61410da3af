"""One learner's run config: RL Zoo's entry of an env (else the project's preset) with the
user's settings on top, validated into a :class:`~trainer.config.TrainConfig` before anything is
written (``trainer.training.train.resolve_config`` calls it for every baseline but B2, whose members
``trainer.training.mixed`` resolves with it one by one).
"""

from __future__ import annotations

from seerl.envspec import make_env
from trainer.config import TrainConfig, TrainRequest
from trainer.envs import default_env_spec, env_family
from trainer.learners.registry import check_algo_fits, get_algo
from trainer.presets.resolve import resolve_settings, split_settings
from trainer.seeds import check_run_seed
from trainer.training.cycle_checks import check_cycle_fits
from trainer.training.perturbation import check_perturbation_settings


def resolve_learner_config(request: TrainRequest, *, cyclic_rate: bool = True) -> TrainConfig:
    """The config of one learner's run (:func:`trainer.training.train.resolve_config`; its
    episode counts already checked, its baseline a name already checked, whose record's
    ``cyclic_rate`` is given)."""
    timesteps, seed = request.timesteps, request.seed
    cycles = 5 if request.cycles is None else request.cycles
    members = min(3, cycles) if request.members is None else request.members
    if request.algo is None:
        raise ValueError("--algo is missing: name the learner (a2c, ppo, sac, ...)")
    spec = get_algo(request.algo)
    if timesteps < 1:
        raise ValueError(f"--timesteps must be >= 1, got {timesteps}")
    if cycles < 1 or cycles > timesteps:
        raise ValueError(f"--cycles must be in [1, timesteps={timesteps}], got {cycles}")
    if members < 1 or members > cycles:
        raise ValueError(f"--members must be in [1, cycles={cycles}], got {members}")
    check_run_seed(seed)
    if request.tensorboard:
        try:
            import tensorboard as _  # noqa: F401
        except ImportError as exc:
            raise ValueError("--tensorboard needs the tensorboard package") from exc
    env_id = request.env_id
    family = env_family(env_id)
    # Eq. 1's rate (the baseline's record says): alpha0 by the rule of trainer.presets.resolve
    resolved = resolve_settings(
        env_id, spec.name, family, request.setting_layers(), cyclic=cyclic_rate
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
        baseline=request.baseline,
        selector=request.selector,
        eval_episodes=request.eval_episodes,
        decide_episodes=request.decide_episodes,
        confirm_episodes=request.confirm_episodes,
        env=default_env_spec(env_id, family, frame_stack=frame_stack),
        family=family,
        hyperparameters=hyper,
        tensorboard=request.tensorboard,
        progress_bar=request.progress_bar,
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
