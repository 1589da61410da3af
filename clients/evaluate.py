"""The evaluation runner behind ``seerl evaluate``: N episodes per strategy on the same seeds.

Episode ``i`` always starts from env seed ``seed + i`` whatever the strategy, so the strategies
(and the references: each single member alone, and the last snapshot alone) are compared on the
same starts. The episodes are played by the core's one evaluator (``seerl.episodes.play``, the
one the trainer's measured returns and decision use): requests carry a seed derived from the
episode's reset seed and the step, so vote tie breaks are reproducible and a server, an
in-process bundle and the trainer give the same returns on the same seeds.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from clients.envs import build_env, env_spec_for, make_checked_env
from clients.remote import Backend
from seerl import __version__
from seerl.episodes import Candidate, Episodes, play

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
    kind: str  # "strategy" | "member" | "last_snapshot" | "default"
    strategy: str | None  # None: the backend's default answer (with members None)
    members: list[int] | None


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
    decision = info.get("decision") or {}
    if config.references and config.members is None and decision.get("winner"):
        # what POST /act answers when a request names neither strategy nor members
        winner = decision["winner"].get("name")
        rows.insert(0, RowPlan(f"default ({winner})", "default", None, None))
    skipped: list[dict] = []
    if not config.references:
        return rows, skipped
    default = info.get("default_strategy") or valid[0]
    if len(members) > 1:
        rows += [RowPlan(f"member {k}", "member", default, [k]) for k in members]
    if any(isinstance(m.get("source"), Mapping) for m in info["members"]):
        return rows, skipped  # an imported bundle: models given side by side, no last snapshot
    # The last snapshot of the run is known when the backend lists every member of the bundle:
    # LocalEnsemble does; the server's /info lists the loaded ones, which are all of them when
    # none was left out (`seerl serve --members all`, or every member selected).
    every = info.get("all_members")
    if not every and (
        info.get("bundle_members") == len(info["members"])
        or any(m.get("selected") is False for m in info["members"])
    ):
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


def _row(plan: RowPlan, episodes: Episodes) -> dict:
    """One row of the evaluation document from the core evaluator's episodes."""
    returns = np.asarray(episodes.returns, dtype=np.float64)
    steps = episodes.env_steps
    return {
        "name": plan.name,
        "kind": plan.kind,
        "strategy": episodes.strategy or plan.strategy,
        "members": list(episodes.members),
        "returns": [float(r) for r in returns],
        "lengths": [int(n) for n in episodes.lengths],
        "agreements": [float(a) for a in episodes.agreements],
        "mean_return": float(returns.mean()),
        "std_return": float(returns.std()),
        "min_return": float(returns.min()),
        "mean_length": float(np.mean(episodes.lengths)),
        "mean_agreement": float(np.mean(episodes.agreements)),
        "actions": steps,
        "seconds": episodes.seconds,
        "actions_per_s": steps / episodes.seconds if episodes.seconds > 0 else 0.0,
    }


def evaluate(backend: Backend, config: EvalConfig, *, source: dict | None = None) -> dict:
    """Run every row and return the evaluation document (what ``--json`` writes).

    The episodes are played by the core's one evaluator (``seerl.episodes.play``): episode i of
    every row starts from reset seed ``config.seed + i``, and its requests carry
    ``seerl.episodes.request_seed`` of that seed and the step, as in the trainer's decision.
    """
    if config.episodes < 1:
        raise ValueError(f"--episodes must be at least 1, got {config.episodes}")
    if config.n_envs < 1:
        raise ValueError(f"--n-envs must be at least 1, got {config.n_envs}")
    if config.max_episode_steps is not None and config.max_episode_steps < 1:
        raise ValueError(f"--max-episode-steps must be at least 1, got {config.max_episode_steps}")
    info = backend.info()
    plans, skipped = plan_rows(info, config)
    spec = env_spec_for(info, config.env_id)
    make_checked_env(info, config.env_id).close()  # a space mismatch fails here, named
    unique: dict[tuple, Candidate] = {}  # (strategy, members) -> one candidate, played once
    for plan in plans:
        key = (plan.strategy, tuple(plan.members or ()))
        unique.setdefault(key, Candidate(plan.name, plan.strategy, _members(plan), plan.kind))
    played = play(
        backend,
        spec,
        list(unique.values()),
        [config.seed + i for i in range(config.episodes)],
        max_episode_steps=config.max_episode_steps,
        in_flight=config.n_envs,
        env_factory=build_env,
        progress=config.progress,
        desc="evaluation episodes",
    )
    by_key = dict(zip(unique, played, strict=True))
    rows = [_row(p, by_key[(p.strategy, tuple(p.members or ()))]) for p in plans]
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


def _members(plan: RowPlan) -> tuple[int, ...] | None:
    return None if plan.members is None else tuple(int(k) for k in plan.members)


def format_table(document: dict) -> str:
    """The human table: one line per row, mean ± std return first, then the worst episode.

    The worst episode is the one number the mean hides: a policy that fails one episode in
    thirty can have the best mean and still be the one a user should not serve.
    """
    header = ("name", "members", "return (mean ± std)", "worst", "length", "agreement", "actions/s")
    lines = [header]
    for r in document["results"]:
        lines.append(
            (
                r["name"],
                ",".join(str(k) for k in r["members"]),
                f"{r['mean_return']:.2f} ± {r['std_return']:.2f}",
                f"{r['min_return']:.2f}",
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
