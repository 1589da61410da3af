"""The run directory of ``seerl import``: the models rolled out for states, written as a run.

Selection needs states and transitions. The models are rolled out in the env for K steps, taking
turns per episode (or per step), seeded; the trainer's :class:`~trainer.envs.TransitionRecorder`
records what it records in training (raw observations, actions, rewards, next_obs, dones) into
the trainer's :class:`~trainer.reservoir.Reservoir` of capacity K, which keeps all K. The run
directory is written with ``trainer.snapshots.store``'s writers (config.json with baseline ``imported``, one
snapshot per model: model.zip, snapshot.json with the model's ``source``, normalization.json;
transitions.npz), so ``seerl select`` and the trainer's export read it as any run.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from stable_baselines3.common.utils import set_random_seed
from tqdm import tqdm

from trainer.config import IMPORTED, TrainConfig
from trainer.envs import build_vec_env, normalization_state
from trainer.importing.sb3_load import ImportedModel
from trainer.reservoir import Reservoir
from trainer.snapshots.measure import episode_defaults, format_measure, measure_model
from trainer.snapshots.store import save_snapshot

ROLLOUT_SWITCHES = ("episode", "step")  # when the acting model changes during the rollout


def rollout(
    models: Sequence[ImportedModel],
    env_spec: dict,
    *,
    steps: int,
    seed: int,
    switch: str = "episode",
    progress: bool = True,
) -> tuple[Reservoir, list[float | None]]:
    """Roll the models out in the env for ``steps`` steps, taking turns per episode or per step.

    Returns (the trainer's Reservoir holding all ``steps`` transitions, per model the mean
    return of the complete episodes it played, None where it completed none or turns were per
    step). Actions are sampled (``deterministic=False``), as the models acted while training.
    """
    if switch not in ROLLOUT_SWITCHES:
        raise ValueError(f"unknown rollout switch {switch!r}; choose from {list(ROLLOUT_SWITCHES)}")
    set_random_seed(seed)  # Python, NumPy and torch: SAC's and PPO's sampled actions, DQN's epsilon
    for i, m in enumerate(models):
        m.model.action_space.seed(seed + i)
    reservoir = Reservoir(steps, seed)
    venv = build_vec_env(env_spec, n_envs=1, seed=seed, reservoir=reservoir)
    returns: list[list[float]] = [[] for _ in models]
    try:
        obs = venv.reset()
        acting, episodes = 0, 0
        for t in tqdm(range(steps), desc="rolling out", unit="step", disable=not progress):
            member = models[acting]
            action, _ = member.model.predict(member.normalise(obs), deterministic=False)
            obs, _, dones, infos = venv.step(action)
            # An episode is what the Monitor records: a whole game on Atari, where the training
            # chain also ends an episode (dones) at each lost life.
            game_over = bool(dones[0]) and "episode" in infos[0]
            if game_over:
                episodes += 1
                if switch == "episode":
                    returns[acting].append(float(infos[0]["episode"]["r"]))
            if switch == "step":
                acting = (t + 1) % len(models)
            elif game_over:
                acting = episodes % len(models)
    finally:
        venv.close()
    return reservoir, [float(np.mean(r)) if r else None for r in returns]


# --------------------------------------------------------------------------- the run directory


def import_config(
    env_id: str,
    models: Sequence[ImportedModel],
    *,
    env_spec: dict,
    family: str,
    members: int,
    selector: str,
    seed: int,
    rollout_steps: int,
    switch: str,
) -> TrainConfig:
    """The config.json of an imported run: baseline ``imported``, one snapshot per model."""
    algos = [m.algo for m in models]
    counts = {a: algos.count(a) for a in dict.fromkeys(algos)}
    policies = sorted({m.zip.policy_class[1] for m in models if m.zip.policy_class})
    return TrainConfig(
        env_id=env_id,
        algo=algos[0] if len(counts) == 1 else "mixed",
        timesteps=sum(m.num_timesteps or 0 for m in models),
        cycles=len(models),
        alpha0=None,
        members=members,
        seed=seed,
        n_envs=1,
        baseline=IMPORTED,
        selector=selector,
        env=env_spec,
        family=family,
        policy=",".join(policies) or "unknown",
        normalize=any(m.vecnormalize is not None for m in models),
        reservoir_size=max(1, rollout_steps),
        algos=",".join(f"{a}:{n}" for a, n in counts.items()),
        resolved_settings={
            "rollout_steps": {"value": rollout_steps, "source": "seerl import"},
            "rollout_switch": {"value": switch, "source": "seerl import"},
        },
    )


def write_import_run(
    run_dir: Path,
    config: TrainConfig,
    models: Sequence[ImportedModel],
    *,
    reservoir: Reservoir | None,
    returns: Sequence[float | None],
) -> Path:
    """The run directory ``seerl select`` reads, written with the trainer's writers."""
    run_dir.mkdir(parents=True, exist_ok=True)
    config.save(run_dir)
    for i, m in enumerate(models):
        record = {
            "index": i,
            "cycle": i + 1,
            "step": m.num_timesteps or 0,
            "train_return": returns[i],
            "lr": None,
            "baseline": IMPORTED,
            "algo": m.algo,
            "seed": m.seed,
            "source": m.source(),
        }
        normalization = None if m.vecnormalize is None else normalization_state(m.vecnormalize)
        episodes = config.eval_episodes
        if episodes is None:
            episodes = episode_defaults(config.family).measure
        if episodes > 0:  # every imported model is measured like a trained snapshot
            measured = measure_model(m.model, m.algo, config.env, normalization, episodes=episodes)
            record["eval"] = measured
            print(format_measure(record, measured), file=sys.stderr)
        save_snapshot(
            run_dir,
            record,
            m.model,
            normalization=normalization,
            reservoir=reservoir if i == len(models) - 1 else None,  # transitions.npz links it
            save_replay=False,
        )
    return run_dir
