"""Checks that a run's M cycles can close as documented: each cycle of c = ceil(T/M) env steps
holds at least one rollout (on-policy) or ends after learning starts (off-policy)."""

from __future__ import annotations

import inspect

from trainer.config import TrainConfig
from trainer.learners.registry import get_algo
from trainer.schedule import cycle_length


def _default(cls: type, name: str):
    param = inspect.signature(cls).parameters.get(name)
    return None if param is None else param.default


def check_cycle_fits(config: TrainConfig) -> None:
    """Refuse runs whose cycles cannot close as documented (rollout or warm-up past a cycle)."""
    spec = get_algo(config.algo)
    hp = config.hyperparameters
    n_envs = config.n_envs
    assert n_envs is not None  # resolved from the preset when the config was built
    c = cycle_length(config.timesteps, config.cycles)
    if (config.cycles - 1) * c >= config.timesteps:
        raise ValueError(
            f"{config.cycles} cycles of c = ceil(T/M) = {c} steps do not fit T = "
            f"{config.timesteps}; use fewer cycles or more timesteps"
        )
    if spec.on_policy:
        n_steps = int(hp.get("n_steps", _default(spec.cls, "n_steps")))
        rollout = n_steps * n_envs
        if rollout > c:
            raise ValueError(
                f"a rollout of {rollout} env steps (n_steps={n_steps} x n_envs={config.n_envs}) "
                f"is longer than a cycle (c = ceil(T/M) = {c}); lower n_steps "
                "(--set n_steps=...) or --n-envs, or raise --timesteps"
            )
    else:
        starts = int(hp.get("learning_starts", _default(spec.cls, "learning_starts")))
        if starts >= c:
            raise ValueError(
                f"learning_starts={starts} is not below the cycle length c = {c}: snapshot 1 "
                "would be untrained; --set learning_starts=... or raise --timesteps"
            )
        freq = hp.get("train_freq", _default(spec.cls, "train_freq"))
        freq_steps = freq if isinstance(freq, int) else None
        if freq_steps is not None and freq_steps * n_envs > c:
            raise ValueError(
                f"train_freq={freq_steps} x n_envs={config.n_envs} env steps exceed the cycle "
                f"length c = {c}; lower train_freq or raise --timesteps"
            )
