"""Tiny-run settings shared by the trainer tests: small nets, short rollouts, small buffers."""

from __future__ import annotations

from pathlib import Path

from trainer.config import TrainConfig, TrainRequest
from trainer.learners.registry import LEARNERS
from trainer.training.train import resolve_config


def tiny_settings(algo: str, **extra) -> dict:
    settings: dict = {"policy_kwargs": {"net_arch": [16, 16]}}
    if LEARNERS[algo].on_policy:
        settings["n_steps"] = 32
    if algo == "ppo":
        settings.update(batch_size=32, n_epochs=2)
    if algo == "trpo":
        settings.update(batch_size=32, n_critic_updates=2)
    if LEARNERS[algo].off_policy:
        settings.update(learning_starts=50, buffer_size=2000)
        if algo != "acer":
            settings["batch_size"] = 32
    if algo == "acer":
        settings.update(n_steps=16, replay_start=100)
    if algo == "rainbow":
        settings.update(train_freq=4, atoms=11, v_min=0.0, v_max=50.0)
    if algo in ("dqn", "qrdqn"):
        settings.update(train_freq=4, gradient_steps=1)
    if algo == "qrdqn":
        settings["policy_kwargs"]["n_quantiles"] = 5
    settings.update(extra)
    return settings


def default_env(algo: str) -> str:
    return "CartPole-v1" if "discrete" in LEARNERS[algo].actions else "Pendulum-v1"


def tiny_config(
    algo: str, timesteps: int = 600, cycles: int = 2, env_id: str | None = None, **kwargs
) -> TrainConfig:
    settings = tiny_settings(algo, **kwargs.pop("settings", {}))
    kwargs.setdefault("n_envs", 1)
    kwargs.setdefault("members", min(2, cycles))
    # a few measuring and deciding episodes: the path runs, the tests stay fast
    for key in ("eval_episodes", "decide_episodes", "confirm_episodes"):
        kwargs.setdefault(key, 2)
    return resolve_config(
        TrainRequest(
            env_id or default_env(algo),
            algo,
            timesteps,
            cycles=cycles,
            settings=settings,
            progress_bar=False,
            **kwargs,
        )
    )


def read_progress(run_dir: Path) -> list[dict]:
    import csv

    with open(Path(run_dir) / "progress.csv") as fh:
        return list(csv.DictReader(fh))
