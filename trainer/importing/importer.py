"""``seerl import``: a bundle from Stable-Baselines3 models trained elsewhere (docs/import.md).

Every argument and every model is checked before anything is written (``trainer.importing.sb3_load``:
the learner of each zip, its spaces against ``ENV_ID``, what the trainer's exporter can write).
The models are then rolled out for K states and written as a run directory
(``trainer.importing.rollout``), on which ``trainer.selection.select.select_and_export`` runs exactly as
``seerl select`` does: the QP of Eq. 2-10 and the trainer's export. With ``--selector all`` (all
members, equal weights) no state is needed: the rollout is skipped unless ``--rollout-steps``
asks for it (selection.json then holds the QP's diagnostics, w, B, KL, and the weights stay
equal).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

from trainer.config import TrainConfig
from trainer.envs import default_env_spec, env_family
from trainer.importing.rollout import ROLLOUT_SWITCHES, import_config, rollout, write_import_run
from trainer.importing.sb3_load import ImportedModel, load_models, parse_model_arg
from trainer.learners.record import action_space_type
from trainer.learners.registry import LEARNERS
from trainer.seeds import check_run_seed
from trainer.selection.bundle import build_run_bundle, default_strategy_for
from trainer.selection.objective import BETA_RANGE, SELECTORS
from trainer.selection.select import (
    _check_out_dir,
    _check_strategy,
    decide_into,
    select_and_export,
)
from trainer.snapshots.measure import (
    check_episode_counts,
    check_measured_selector,
    episode_defaults,
)

DEFAULT_ROLLOUT_STEPS = 10_000  # K, as the trainer's reservoir
DEFAULT_MEMBERS = 3  # m, as a training run's
NO_STATES_SELECTORS = ("all",)  # selectors that need no sampled state


def _check_out(out: Path, run_dir: Path | None) -> None:
    """The bundle target: a new path or an existing bundle, never the kept run directory."""
    if run_dir is not None:
        _check_out_dir(run_dir, out)
    elif out.exists() and (
        not out.is_dir() or (any(out.iterdir()) and not (out / "manifest.json").is_file())
    ):
        raise FileExistsError(f"--out {out} exists and is not a bundle; choose another path")


def _check_run_dir(run_dir: Path) -> None:
    if run_dir.exists() and (not run_dir.is_dir() or any(run_dir.iterdir())):
        raise FileExistsError(f"--run-dir {run_dir} exists and is not empty; choose another path")


def import_models(
    env_id: str,
    model_paths: Sequence[str],
    *,
    out_dir: str | os.PathLike,
    algo: str | None = None,
    members: int | None = None,
    selector: str = "eval-return",
    rollout_steps: int | None = None,
    rollout_switch: str = "episode",
    vecnormalize: Sequence[str | os.PathLike] = (),
    no_vecnormalize: Sequence[str] = (),
    seed: int = 0,
    strategy: str | None = None,
    beta: float = 1.0,
    run_dir: str | os.PathLike | None = None,
    rank_by: str | None = None,
    eval_episodes: int | None = None,
    decide_episodes: int | None = None,
    confirm_episodes: int | None = None,
    progress: bool = True,
    note: Callable[[str], None] | None = None,
) -> Path:
    """Bundle SB3 models: load and check them, roll them out, select, export; returns the bundle.

    Args:
        env_id: the gymnasium id the models act in (built as ``seerl train`` builds it).
        model_paths: ``PATH`` or ``ALGO:PATH`` per model (SB3 zips).
        out_dir: the bundle directory (replaced atomically).
        algo: the learner of every model, instead of reading it from each zip.
        members: m, members to select (default min(3, models)).
        selector: a key of ``trainer.selection.objective.SELECTORS``.
        rollout_steps: K, transitions to collect (default 10,000; 0, the default with
            ``--selector all``, skips the rollout).
        rollout_switch: the acting model changes every ``episode`` or every ``step``.
        vecnormalize: SB3 VecNormalize files, ``MODEL=STATS`` each (an unnamed ``STATS``: for
            the only model, or one per model in order); a model given none takes RL Zoo's
            ``vecnormalize.pkl`` found beside it.
        no_vecnormalize: models served on raw observations though statistics lie beside them
            or their zip says they learned behind VecNormalize.
        seed: seeds the rollout (env, sampled actions) and selection (vote ties, SAC samples).
        strategy, beta: as ``seerl select``.
        run_dir: keep the run directory there (``seerl select RUN_DIR`` then selects again);
            default a temporary one, removed at the end.
        eval_episodes, decide_episodes, confirm_episodes: as ``seerl train``: every model is
            measured on N greedy episodes, and the decision between the candidates (each
            model, each strategy over the selected ones) sets the default answer.
        note: receives what is not an error (an RL Zoo VecNormalize file used, found beside
            its model).
    """
    # --- every argument first, before a model is loaded
    seed = check_run_seed(seed)
    check_episode_counts(
        eval_episodes=eval_episodes,
        decide_episodes=decide_episodes,
        confirm_episodes=confirm_episodes,
    )
    if selector not in SELECTORS:
        raise ValueError(f"unknown selector {selector!r}; choose from {sorted(SELECTORS)}")
    check_measured_selector(selector, eval_episodes)
    if algo is not None and algo.lower() not in LEARNERS:
        raise ValueError(f"unknown algorithm {algo!r}; choose from {sorted(LEARNERS)}")
    if rollout_switch not in ROLLOUT_SWITCHES:
        raise ValueError(
            f"--rollout-switch must be one of {list(ROLLOUT_SWITCHES)}, got {rollout_switch!r}"
        )
    if not (BETA_RANGE[0] <= float(beta) <= BETA_RANGE[1]):
        raise ValueError(f"beta must be in [{BETA_RANGE[0]:g}, {BETA_RANGE[1]:g}]; got {beta}")
    if rollout_steps is None:
        rollout_steps = 0 if selector in NO_STATES_SELECTORS else DEFAULT_ROLLOUT_STEPS
    if isinstance(rollout_steps, bool) or not isinstance(rollout_steps, int) or rollout_steps < 0:
        raise ValueError(f"--rollout-steps must be an integer >= 0, got {rollout_steps!r}")
    if rollout_steps == 0 and selector not in NO_STATES_SELECTORS:
        raise ValueError(
            f"--selector {selector} selects on sampled states: --rollout-steps must be >= 1 "
            f"(0 skips the rollout, which only {list(NO_STATES_SELECTORS)} can do without)"
        )
    args = [parse_model_arg(p, algo) for p in model_paths]
    n_models = len(args)
    if n_models == 0:
        raise ValueError("give at least one MODEL.zip")
    m = min(DEFAULT_MEMBERS, n_models) if members is None else int(members)
    if not 1 <= m <= n_models:
        raise ValueError(f"--members must be in [1, {n_models}] (the models given), got {m}")
    out = Path(out_dir)
    kept = None if run_dir is None else Path(run_dir)
    if kept is not None:
        _check_run_dir(kept)
    _check_out(out, kept)
    family = env_family(env_id)  # an unknown env id: ValueError naming it
    env_spec = default_env_spec(env_id, family)

    models = load_models(
        env_id,
        args,
        env_spec=env_spec,
        vecnormalize=vecnormalize,
        no_vecnormalize=no_vecnormalize,
        note=note,
    )
    _check_strategy(strategy, action_space_type(models[0].model.action_space) == "discrete")
    config = import_config(
        env_id,
        models,
        env_spec=env_spec,
        family=family,
        members=m,
        selector=selector,
        seed=seed,
        rollout_steps=rollout_steps,
        switch=rollout_switch,
    )
    config.eval_episodes = eval_episodes
    config.decide_episodes = decide_episodes
    config.confirm_episodes = confirm_episodes
    config.rank_by = rank_by or config.rank_by

    # --- the rollout, the run directory, selection and export
    reservoir = None
    returns: list[float | None] = [None] * n_models
    if rollout_steps > 0:
        reservoir, returns = rollout(
            models,
            env_spec,
            steps=rollout_steps,
            seed=seed,
            switch=rollout_switch,
            progress=progress,
        )
    work = kept or Path(tempfile.mkdtemp(prefix="seerl-import-"))
    try:
        write_import_run(work, config, models, reservoir=reservoir, returns=returns)
        if reservoir is None:
            return _export_all(
                work, config, models, out, strategy=strategy, seed=seed, progress=progress
            )
        return select_and_export(
            work,
            members=m,
            selector=selector,
            beta=beta,
            out_dir=out,
            strategy=strategy,
            seed=seed,
            eval_episodes=eval_episodes,
            decide_episodes=decide_episodes,
            confirm_episodes=confirm_episodes,
            rank_by=rank_by,
            progress=progress,
        )
    finally:
        if kept is None:
            shutil.rmtree(work, ignore_errors=True)


def _export_all(
    run_dir: Path,
    config: TrainConfig,
    models: Sequence[ImportedModel],
    out: Path,
    *,
    strategy: str | None,
    seed: int,
    progress: bool,
) -> Path:
    """``--selector all`` without states: every member, equal weights, no QP; then the
    decision, as after any selection."""
    indices = list(range(len(models)))
    weights = [1.0 / len(models)] * len(models)
    strategy = strategy or default_strategy_for(models[0].model.action_space)
    selection = {
        "selector": "all",
        "strategy": strategy,
        "m": len(models),
        "beta": None,
        "chosen": indices,
        "weights": weights,
        "n_states": 0,  # no rollout: nothing was evaluated
        "algo": config.algo,
        "member_algorithms": [m.algo for m in models],
        "env_id": config.env_id,
        "snapshots": indices,
        "seed": seed,
    }
    content = build_run_bundle(
        run_dir, chosen=indices, weights=weights, selection=selection, default_strategy=strategy
    )
    defaults = episode_defaults(config.family)
    decide = defaults.decide if config.decide_episodes is None else config.decide_episodes
    confirm = defaults.confirm if config.confirm_episodes is None else config.confirm_episodes
    if decide > 0:
        decide_into(content, out, decide, confirm, rank_by=config.rank_by, progress=progress)
    return content.write(out)
