"""Episode returns of a bundle, in-process: the served ensemble stepped through its own env.

What ``seerl experiment`` reports per run. It drives the same core as ``POST /act`` (the bundle's
fused forward, ``seerl.combine``), so a run's number is the number the server would score; the
trainer cannot use ``clients.evaluate`` (the trainer depends on ``seerl`` only), and this loop is
deliberately small: one env, one episode after another, deterministic actions.
"""

from __future__ import annotations

import os

import numpy as np

from seerl.bundle import load_bundle
from seerl.combine import combine, member_outputs
from seerl.ensemble import action_kind
from seerl.envspec import make_env
from seerl.spaces import BoxSpace, check_observations
from seerl.strategies import strategies_for


def evaluate_bundle(
    bundle_dir: str | os.PathLike,
    *,
    episodes: int,
    seed: int = 0,
    strategy: str | None = None,
    max_episode_steps: int | None = None,
) -> list[float]:
    """Undiscounted returns of ``episodes`` episodes of the bundle's ensemble (selected members).

    Args:
        bundle_dir: a bundle written by the trainer (its manifest names the env).
        episodes: how many episodes; episode k resets the env with ``seed + k``.
        seed: first reset seed (vote ties use the step number as their seed, as a client does).
        strategy: ensemble strategy; default the bundle's ``default_strategy``.
        max_episode_steps: stop an episode after this many steps (default: the env's own limit).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    bundle = load_bundle(bundle_dir)
    ensemble = bundle.ensemble()
    kind = action_kind(bundle.action_space)
    valid = strategies_for(kind)
    name = strategy or bundle.manifest.get("default_strategy")
    if name not in valid:
        if strategy is not None:
            raise ValueError(
                f"strategy {strategy!r} does not fit {kind} actions; choose from {valid}"
            )
        name = valid[0]
    space = bundle.action_space
    box = isinstance(space, BoxSpace)
    rows = np.arange(len(bundle.members))
    weights = np.asarray(bundle.weights, dtype=np.float64)
    env = make_env(bundle.manifest["env"])
    returns = []
    try:
        for k in range(episodes):
            obs, _ = env.reset(seed=seed + k)
            total, step, done = 0.0, 0, False
            while not done:
                batch = check_observations(
                    np.asarray(obs)[None], bundle.observation_space, batched=True
                )
                combined = combine(
                    member_outputs(ensemble, batch),
                    kind=kind,
                    head=ensemble.heads,
                    action_shape=tuple(space.shape),
                    rows=rows,
                    strategy=name,
                    weights=weights,
                    low=space.low if box else None,
                    high=space.high if box else None,
                    seed=step,
                )
                action = combined.actions[0]  # () int64 or (*action_shape,) float32
                obs, reward, terminated, truncated, _ = env.step(int(action) if not box else action)
                total += float(reward)
                step += 1
                done = terminated or truncated
                if max_episode_steps is not None and step >= max_episode_steps:
                    done = True
            returns.append(total)
    finally:
        env.close()
    return returns
