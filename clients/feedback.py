"""Clients that report their episodes' returns to a server's strategy ``auto`` (docs/auto.md).

- :func:`play_reported`: what ``seerl evaluate --server URL --report-returns`` runs. Episode ``i``
  starts from env seed ``seed + i``, every step is one ``POST /act`` carrying the episode's id,
  and the return is reported at its end; the table is per candidate the server assigned.
  ``n_envs`` episodes run side by side, one thread and one connection each: a small fleet.
- :class:`ReportingEnv`: a gymnasium wrapper for a :class:`clients.remote.RemotePolicy` made with
  ``report_returns=True``; each ``reset`` opens an episode, its end reports the return, so
  Stable-Baselines3's ``evaluate_policy`` feeds the bandit unchanged.
"""

from __future__ import annotations

import statistics
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from clients.client import SeerlClient
from clients.envs import build_env, env_spec_for
from clients.wire import new_episode_id


class EpisodePolicy(Protocol):
    """What :class:`ReportingEnv` drives (a :class:`clients.remote.RemotePolicy`): the open
    episode's id, and the client that reports it."""

    episode: str | None
    client: SeerlClient


def play_one(
    client: SeerlClient,
    env: Any,
    seed: int,
    *,
    strategy: str | None,
    max_episode_steps: int | None = None,
) -> dict[str, Any]:
    """One episode against the server under ``strategy`` (None: the server's default answer),
    reported at its end; the episode's record with the server's acknowledgement."""
    episode = new_episode_id()
    obs, _ = env.reset(seed=seed)
    total, length, candidate = 0.0, 0, None
    while True:
        result = client.act(obs, episode=episode, strategy=strategy)
        candidate = result.candidate
        obs, reward, terminated, truncated, _ = env.step(result.action)
        total += float(reward)
        length += 1
        if terminated or truncated or (max_episode_steps and length >= max_episode_steps):
            break
    ack = client.report(episode, total, length) if candidate is not None else None
    return {
        "episode": episode,
        "seed": seed,
        "candidate": candidate,
        "return": total,
        "length": length,
        "reported": ack is not None,
    }


def play_reported(
    client: SeerlClient,
    *,
    episodes: int,
    seed: int = 0,
    strategy: str | None = "auto",
    n_envs: int = 1,
    env_id: str | None = None,
    max_episode_steps: int | None = None,
    progress: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """``episodes`` reported episodes, ``n_envs`` at a time; the document ``--json`` writes."""
    if episodes < 1 or n_envs < 1:
        raise ValueError(f"episodes and n_envs must be >= 1, got {episodes} and {n_envs}")
    info = client.info()
    spec = env_spec_for(info, env_id)
    local = threading.local()
    clients: list[SeerlClient] = []
    lock = threading.Lock()

    def run(i: int) -> dict[str, Any]:
        if not hasattr(local, "client"):
            local.client, local.env = client.twin(), build_env(spec)
            with lock:
                clients.append(local.client)
        record = play_one(local.client, local.env, seed + i, strategy=strategy,
                          max_episode_steps=max_episode_steps)  # fmt: skip
        if progress is not None:
            progress(record)
        return record

    try:
        with ThreadPoolExecutor(max_workers=min(n_envs, episodes)) as pool:
            records = list(pool.map(run, range(episodes)))
    finally:
        for twin in clients:
            twin.close()
    unreported = [r for r in records if not r["reported"]]
    if unreported:
        raise ValueError(
            f"the server served {len(unreported)} of {episodes} episodes without a candidate: "
            "it does not run strategy auto for them (start it with --default auto, or ask for "
            "--strategy auto)"
        )
    return {
        "format": "seerl-reported-episodes/1",
        "bundle": info.get("bundle"),
        "env": spec,
        "strategy": strategy,
        "episodes": records,
        "candidates": candidate_table(records),
        "after": client.info().get("auto"),
    }


def candidate_table(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per candidate the episodes it served here: count, share, mean and std of the returns."""
    by: dict[str, list[float]] = {}
    for record in records:
        by.setdefault(str(record["candidate"]), []).append(float(record["return"]))
    rows = []
    for name, returns in sorted(by.items(), key=lambda kv: -len(kv[1])):
        rows.append(
            {
                "candidate": name,
                "episodes": len(returns),
                "share": len(returns) / len(records),
                "mean": statistics.fmean(returns),
                "std": statistics.stdev(returns) if len(returns) > 1 else 0.0,
            }
        )
    return rows


def format_reported(document: dict[str, Any]) -> str:
    """The per-candidate table, and the server's bandit after the run."""
    lines = [
        f"{len(document['episodes'])} episodes reported to bundle {document['bundle']}",
        f"{'candidate':<24} {'episodes':>8} {'share':>7} {'mean':>10} {'std':>9}",
    ]
    for row in document["candidates"]:
        lines.append(
            f"{row['candidate']:<24} {row['episodes']:>8} {100 * row['share']:>6.1f}% "
            f"{row['mean']:>10.2f} {row['std']:>9.2f}"
        )
    after = document.get("after")
    if after:
        leader = after["arms"][after["leader"]]["name"]
        lines.append(
            f"server: {after['episodes']} auto episodes reported in all, leader {leader!r}, "
            f"conservative margin {after['margin']:.1f}"
        )
    return "\n".join(lines)


class ReportingEnv(gym.Wrapper):
    """Opens an episode of ``policy`` at each reset and reports its return at its end."""

    def __init__(self, env: gym.Env, policy: EpisodePolicy) -> None:
        super().__init__(env)
        self.policy = policy
        self.total, self.length = 0.0, 0
        self.acknowledged: list[dict[str, Any]] = []  # the server's answers, in order

    def reset(self, **kwargs: Any) -> Any:
        self.policy.episode = new_episode_id()
        self.total, self.length = 0.0, 0
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> Any:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.total += float(np.asarray(reward).sum())
        self.length += 1
        if (terminated or truncated) and self.policy.episode is not None:
            ack = self.policy.client.report(self.policy.episode, self.total, self.length)
            self.acknowledged.append(ack)
            info = {**info, "seerl_report": ack}
            self.policy.episode = None
        return obs, reward, terminated, truncated, info
