"""The evaluation runner behind ``seerl evaluate``: N episodes per strategy on the same seeds.

Episode ``i`` always starts from env seed ``seed + i`` whatever the strategy, so the strategies
(and the references: each single member alone, and the last snapshot alone) are compared on the
same starts. Requests carry a seed derived from the evaluation seed and the step count, so vote
tie breaks are reproducible and a server and an in-process bundle give the same returns.
"""

from __future__ import annotations

import datetime as dt
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from clients.envs import env_spec_for, make_checked_vec_env
from clients.remote import Backend
from seerl import __version__

EVAL_FORMAT = "seerl-evaluation/1"


@dataclass(frozen=True)
class EvalConfig:
    """What ``seerl evaluate`` runs; each field is one flag."""

    episodes: int  # episodes per strategy (and per reference)
    strategies: Sequence[str] | str = "all"  # "all" (those that fit the action space) or names
    members: Sequence[int] | None = None  # members to aggregate; None = all the backend loaded
    seed: int = 0  # episode i starts from env seed `seed + i`
    n_envs: int = 1  # envs stepped side by side (subprocesses when > 1)
    env_id: str | None = None  # override of the bundle's env id (its wrappers are kept)
    max_episode_steps: int | None = None  # cut episodes at this many steps (counted truncated)
    references: bool = True  # also run each single member and the last snapshot alone
    progress: bool = True  # tqdm bars on stderr


@dataclass(frozen=True)
class RowPlan:
    name: str  # the table label: a strategy name, "member 3" or "last snapshot (4)"
    kind: str  # "strategy" | "member" | "last_snapshot"
    strategy: str
    members: list[int] | None


@dataclass
class EvalRow:
    """The episodes of one strategy (or one reference)."""

    plan: RowPlan
    returns: list[float] = field(default_factory=list)
    lengths: list[int] = field(default_factory=list)
    agreements: list[float] = field(default_factory=list)  # per-episode mean agreement
    actions: int = 0
    seconds: float = 0.0
    members_used: list[int] = field(default_factory=list)

    def to_json(self) -> dict:
        returns = np.asarray(self.returns, dtype=np.float64)
        return {
            "name": self.plan.name,
            "kind": self.plan.kind,
            "strategy": self.plan.strategy,
            "members": self.members_used,
            "returns": [float(r) for r in returns],
            "lengths": [int(n) for n in self.lengths],
            "agreements": [float(a) for a in self.agreements],
            "mean_return": float(returns.mean()),
            "std_return": float(returns.std()),
            "mean_length": float(np.mean(self.lengths)),
            "mean_agreement": float(np.mean(self.agreements)),
            "actions": self.actions,
            "seconds": self.seconds,
            "actions_per_s": self.actions / self.seconds if self.seconds > 0 else 0.0,
        }


def _strategy_names(info: dict) -> list[str]:
    return [s["name"] if isinstance(s, dict) else str(s) for s in info.get("strategies", [])]


def plan_rows(info: dict, config: EvalConfig) -> tuple[list[RowPlan], list[dict]]:
    """The rows to run and the references skipped (with the reason)."""
    valid = _strategy_names(info)
    if config.strategies == "all" or list(config.strategies) == ["all"]:
        names = valid
    else:
        names = list(config.strategies)
        bad = [s for s in names if s not in valid]
        if bad:
            raise ValueError(f"strategies {bad} do not fit this bundle; choose from {valid}")
    loaded = [int(m["index"]) for m in info["members"]]
    members = loaded if config.members is None else [int(k) for k in config.members]
    unknown = sorted(set(members) - set(loaded))
    if unknown or not members:
        raise ValueError(f"--members {members}: the loaded members are {loaded}")
    ensemble = None if config.members is None else members
    rows = [RowPlan(s, "strategy", s, ensemble) for s in names]
    skipped: list[dict] = []
    if not config.references:
        return rows, skipped
    default = info.get("default_strategy") or valid[0]
    if len(members) > 1:
        rows += [RowPlan(f"member {k}", "member", default, [k]) for k in members]
    # The last snapshot of the run is known when the backend lists every member of the bundle:
    # LocalEnsemble does; the server's /info lists the loaded ones, which are all of them when
    # some are not selected (`seerl serve --members all`).
    every = info.get("all_members")
    if not every and any(m.get("selected") is False for m in info["members"]):
        every = info["members"]
    if not every:
        reason = "the backend lists only its selected members (serve with --members all)"
        skipped.append({"name": "last snapshot", "reason": reason})
        return rows, skipped
    last = max(every, key=lambda m: (int(m.get("cycle") or 0), int(m["index"])))
    last_index = int(last["index"])
    if last_index in loaded:
        rows.append(
            RowPlan(f"last snapshot ({last_index})", "last_snapshot", default, [last_index])
        )
    else:
        skipped.append(
            {
                "name": f"last snapshot ({last_index})",
                "reason": "not loaded by the backend (load all members to include it)",
            }
        )
    return rows, skipped


def plural(n: int, noun: str) -> str:
    """``1 episode``, ``3 episodes``."""
    return f"{n} {noun}{'' if n == 1 else 's'}"


def request_seed(seed: int, step: int) -> int:
    """The per-request seed at step ``step`` of a row: reproducible, different at every step."""
    return (seed * 1_000_003 + step) % 2**31


def _idle_action(space: Any) -> np.ndarray:
    """A valid action for an env slot with no episode left to run (its results are ignored)."""
    if hasattr(space, "n"):
        return np.asarray(0, dtype=np.int64)
    return np.clip(np.zeros(space.shape, dtype=space.dtype), space.low, space.high)


def run_row(backend: Backend, env: Any, plan: RowPlan, config: EvalConfig) -> EvalRow:
    """``config.episodes`` episodes of one row on the vector env ``env`` (autoreset off)."""
    from tqdm import tqdm

    k_envs, n_episodes = env.num_envs, config.episodes
    row = EvalRow(plan)
    results: dict[int, tuple[float, int, float]] = {}
    slot_episode = np.full(k_envs, -1)  # the episode index each slot runs, -1 when idle
    ret, length, agree = np.zeros(k_envs), np.zeros(k_envs, dtype=np.int64), np.zeros(k_envs)
    next_episode = 0

    def assign(slots: np.ndarray) -> list[int | None]:
        nonlocal next_episode
        seeds: list[int | None] = [None] * k_envs
        for i in np.flatnonzero(slots):
            if next_episode < n_episodes:
                slot_episode[i], seeds[i] = next_episode, config.seed + next_episode
                next_episode += 1
            else:
                slot_episode[i] = -1
            ret[i], length[i], agree[i] = 0.0, 0, 0.0
        return seeds

    obs, _ = env.reset(seed=assign(np.ones(k_envs, dtype=bool)))
    idle = np.stack([_idle_action(env.single_action_space)] * k_envs)
    bar = tqdm(
        total=n_episodes, desc=plan.name, unit="ep", disable=not config.progress, leave=False
    )
    start, step = time.perf_counter(), 0
    while (slot_episode >= 0).any():
        active = np.flatnonzero(slot_episode >= 0)
        result = backend.act_batch(
            obs[active],
            strategy=plan.strategy,
            members=plan.members,
            seed=request_seed(config.seed, step),
        )
        row.members_used = result.members
        actions = idle.copy()
        actions[active] = result.actions
        obs, reward, terminated, truncated, _ = env.step(actions)
        step += 1
        row.actions += len(active)
        ret[active] += reward[active]
        length[active] += 1
        agree[active] += result.agreement
        done = terminated | truncated
        if config.max_episode_steps is not None:
            done |= length >= config.max_episode_steps
        finished = [int(i) for i in active if done[i]]
        for i in finished:
            results[int(slot_episode[i])] = (float(ret[i]), int(length[i]), agree[i] / length[i])
        bar.update(len(finished))
        if done.any():
            new_obs, _ = env.reset(seed=assign(done), options={"reset_mask": done})
            obs[done] = new_obs[done]
    bar.close()
    row.seconds = time.perf_counter() - start
    for i in range(n_episodes):
        episode_return, episode_length, mean_agreement = results[i]
        row.returns.append(episode_return)
        row.lengths.append(episode_length)
        row.agreements.append(mean_agreement)
    return row


def evaluate(backend: Backend, config: EvalConfig, *, source: dict | None = None) -> dict:
    """Run every row and return the evaluation document (what ``--json`` writes)."""
    if config.episodes < 1:
        raise ValueError(f"--episodes must be at least 1, got {config.episodes}")
    if config.n_envs < 1:
        raise ValueError(f"--n-envs must be at least 1, got {config.n_envs}")
    if config.max_episode_steps is not None and config.max_episode_steps < 1:
        raise ValueError(f"--max-episode-steps must be at least 1, got {config.max_episode_steps}")
    info = backend.info()
    plans, skipped = plan_rows(info, config)
    spec = env_spec_for(info, config.env_id)
    env = make_checked_vec_env(info, config.env_id, min(config.n_envs, config.episodes))
    rows: list[dict] = []
    done: dict[tuple, dict] = {}  # (strategy, members) -> row: the last snapshot is often a member
    try:
        for plan in plans:
            key = (plan.strategy, tuple(plan.members or ()))
            if key not in done:
                done[key] = run_row(backend, env, plan, config).to_json()
            rows.append({**done[key], "name": plan.name, "kind": plan.kind})
    finally:
        env.close()
    return {
        "format": EVAL_FORMAT,
        "seerl_version": __version__,
        "created": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "source": source or {},
        "bundle": info.get("bundle"),
        "env": spec,
        "episodes": config.episodes,
        "seed": config.seed,
        "episode_seeds": [config.seed + i for i in range(config.episodes)],
        "n_envs": min(config.n_envs, config.episodes),
        "max_episode_steps": config.max_episode_steps,
        "results": rows,
        "skipped": skipped,
    }


def format_table(document: dict) -> str:
    """The human table: one line per row, mean ± std return first."""
    header = ("name", "members", "return (mean ± std)", "length", "agreement", "actions/s")
    lines = [header]
    for r in document["results"]:
        lines.append(
            (
                r["name"],
                ",".join(str(k) for k in r["members"]),
                f"{r['mean_return']:.2f} ± {r['std_return']:.2f}",
                f"{r['mean_length']:.1f}",
                f"{r['mean_agreement']:.3f}",
                f"{r['actions_per_s']:.0f}",
            )
        )
    widths = [max(len(line[i]) for line in lines) for i in range(len(header))]
    out = [
        "  ".join(
            c.ljust(w) if i < 2 else c.rjust(w)
            for i, (c, w) in enumerate(zip(line, widths, strict=True))
        )
        for line in lines
    ]
    out.insert(1, "  ".join("-" * w for w in widths))
    episodes, first = int(document["episodes"]), int(document["seed"])
    seeds = f"seed {first}" if episodes == 1 else f"seeds {first}..{first + episodes - 1}"
    title = (
        f"bundle {document['bundle']} on {document['env']['id']}: "
        f"{plural(episodes, 'episode')} per row, {seeds}"
    )
    notes = [f"skipped {s['name']}: {s['reason']}" for s in document.get("skipped", [])]
    return "\n".join([title, *out, *notes])
