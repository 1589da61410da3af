"""Episode returns of a bundle, in-process: the served ensemble stepped through its own env.

What ``seerl experiment`` reports per run. It drives the same object as ``POST /act``
(``seerl.served.ServedEnsemble``), so a run's number is the number the server would score; the
trainer cannot use ``clients.evaluate`` (the trainer depends on ``seerl`` only), and this loop is
deliberately small: one env, one episode after another, deterministic actions.
"""

from __future__ import annotations

import os

import numpy as np

from seerl.envspec import make_env
from seerl.served import ServedEnsemble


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
        strategy: ensemble strategy; default the bundle's ``default_strategy`` (the rule of
            ``seerl.served``; one that does not fit the action kind is a ValueError).
        max_episode_steps: stop an episode after this many steps (default: the env's own limit).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    served = ServedEnsemble.load(bundle_dir, strategy=strategy)
    box = served.kind == "continuous"
    env = make_env(served.bundle.manifest["env"])
    returns = []
    try:
        for k in range(episodes):
            obs, _ = env.reset(seed=seed + k)
            total, step, done = 0.0, 0, False
            while not done:
                answer = served.act_batch(np.asarray(obs)[None], seed=step)
                action = answer.actions[0]  # () int64 or (*action_shape,) float32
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
