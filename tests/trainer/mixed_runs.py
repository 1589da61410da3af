"""Tiny real B2 runs (``seerl train --baseline mixed``) shared by the trainer and server tests."""

from __future__ import annotations

from pathlib import Path

from seerl.cli import main

# Small nets and short rollouts; each learner's own settings go in its table (ALGO.KEY=VALUE).
CARTPOLE_MIX = "a2c:1,acer:1,acktr:1"
CARTPOLE_SETTINGS = (
    "policy_kwargs.net_arch=[16,16]",
    "reservoir_size=200",
    "a2c.n_steps=32",
    "acktr.n_steps=32",
    "acer.n_steps=16",
    "acer.replay_start=100",
    "acer.learning_starts=50",
    "acer.buffer_size=2000",
)
PENDULUM_MIX = "sac:1,td3:1"
PENDULUM_SETTINGS = (
    "policy_kwargs.net_arch=[16,16]",
    "reservoir_size=200",
    "learning_starts=50",
    "buffer_size=2000",
    "batch_size=32",
)


def mixed_train_args(
    out: Path, *extra: str, env: str, algos: str, timesteps: int, settings=()
) -> list[str]:
    args = ["train", env, "--baseline", "mixed", "--algos", algos, "--timesteps", str(timesteps)]
    for item in settings:
        args += ["--set", item]
    return [*args, "--n-envs", "1", "--no-progress", "--out", str(out), *extra]


def train_mixed_cartpole(out: Path, *extra: str) -> Path:
    """a2c, acer, acktr with 300 env steps each on CartPole; returns the run directory."""
    args = mixed_train_args(
        out, *extra, env="CartPole-v1", algos=CARTPOLE_MIX, timesteps=900,
        settings=CARTPOLE_SETTINGS,
    )  # fmt: skip
    if main(args) != 0:
        raise RuntimeError(f"seerl {' '.join(args)} failed")
    return out


def train_mixed_pendulum(out: Path) -> Path:
    """sac and td3 with 300 env steps each on Pendulum; returns the run directory."""
    args = mixed_train_args(
        out, env="Pendulum-v1", algos=PENDULUM_MIX, timesteps=600, settings=PENDULUM_SETTINGS
    )
    if main(args) != 0:
        raise RuntimeError(f"seerl {' '.join(args)} failed")
    return out
