"""Episodes of a served ensemble: the one evaluator behind every measured return.

Training-time returns of each snapshot, the decision between candidates (``trainer.selection.decision``),
``seerl evaluate`` (``clients.evaluate``) and the experiments all play episodes through
:func:`play`, so one candidate scores the same on the same reset seeds wherever it is measured.

A *candidate* is a strategy over a set of members (one member alone is a candidate too). Episode
``k`` of every candidate starts from reset seed ``seeds[k]`` (paired episodes), and the request
at step ``t`` of that episode carries the seed :func:`request_seed` ``(seeds[k], t)``: vote ties
draw from it, so two candidates break their ties alike on the same episode whatever else is
played beside it.

With a :class:`~seerl.served.ServedEnsemble` (or a wrapper exposing one as ``.served``) the
episodes in flight share one forward per member set per step, through the stack of those members
alone (``ServedEnsemble.stack``: what the server answers them with, so a served candidate acts
bitwise as it was measured), and each candidate combines its own rows in one call, each row with its episode's request seed (``row_seeds``: the same
answer as one request per episode); any other actor with ``act_batch(observations, strategy=, members=, seed=)`` (a
``SeerlClient`` over HTTP) gets one request per candidate per step, one per episode for the
discrete strategies, whose ties draw from the seed.

Reset seeds are drawn from disjoint ranges (:data:`SEED_RANGES`), so the episodes that measure a
snapshot, those that decide and those that confirm never overlap, nor overlap the evaluation
seeds an experiment reports on (below 1,000,000).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from seerl.combine import MemberOutputs
from seerl.envspec import make_env
from seerl.random_streams import own_random_streams
from seerl.resolved import ResolvedRequest
from seerl.served import ServedEnsemble
from seerl.strategies import get_strategy

# First reset seed of each kind of episode; a range holds up to 1,000,000 episodes.
SEED_RANGES: dict[str, int] = {
    "snapshot": 1_000_000,  # the measured return of every snapshot of a run (training time)
    "decision": 2_000_000,  # the decision's episodes (every candidate)
    "confirmation": 3_000_000,  # the winner and the last snapshot, on fresh episodes
}
SEED_RANGE_SIZE = 1_000_000


def episode_seeds(purpose: str, n: int) -> list[int]:
    """The ``n`` reset seeds of one kind of episode (a key of :data:`SEED_RANGES`)."""
    if purpose not in SEED_RANGES:
        raise ValueError(f"unknown episode purpose {purpose!r}; choose from {list(SEED_RANGES)}")
    if not 0 <= n <= SEED_RANGE_SIZE:
        raise ValueError(f"episodes must be in [0, {SEED_RANGE_SIZE}], got {n}")
    return [SEED_RANGES[purpose] + k for k in range(n)]


def request_seed(reset_seed: int, step: int) -> int:
    """The request seed at step ``step`` of the episode reset with ``reset_seed``."""
    return (int(reset_seed) * 1_000_003 + int(step)) % 2**31


@dataclass(frozen=True)
class Candidate:
    """One policy to play: ``strategy`` over ``members`` (None: the actor's default for each)."""

    name: str  # the table label: "snapshot 3", "weight average", "density", "default"
    strategy: str | None = None
    members: tuple[int, ...] | None = None
    kind: str = "strategy"  # "snapshot" | "weight-average" | "strategy" | "default"


@dataclass
class Episodes:
    """The episodes one candidate played, in seed order."""

    candidate: Candidate
    seeds: list[int]
    returns: list[float] = field(default_factory=list)
    lengths: list[int] = field(default_factory=list)
    agreements: list[float] = field(default_factory=list)  # per-episode mean agreement
    strategy: str | None = None  # what the actor answered with
    members: list[int] = field(default_factory=list)
    seconds: float = 0.0  # this candidate's share of the wall time (forward, combine, env)

    @property
    def env_steps(self) -> int:
        return int(sum(self.lengths))

    def summary(self) -> dict[str, Any]:
        """Mean, sample std and a 95 % t-interval of the mean return, with the raw episodes."""
        returns = np.asarray(self.returns, dtype=np.float64)
        n = returns.size
        mean = float(returns.mean()) if n else float("nan")
        std = float(returns.std(ddof=1)) if n > 1 else 0.0
        half = _t975(n - 1) * std / np.sqrt(n) if n > 1 else 0.0
        return {
            "name": self.candidate.name,
            "kind": self.candidate.kind,
            "strategy": self.strategy,
            "members": list(self.members),
            "episodes": n,
            "mean": mean,
            "std": std,
            "ci95": [mean - half, mean + half],
            "seeds": list(self.seeds),
            "returns": [float(r) for r in returns],
            "lengths": [int(n) for n in self.lengths],
            "env_steps": self.env_steps,
            "seconds": self.seconds,
        }


# Student's t quantile t_{0.975, df} for df = 1..30; the normal 1.96 beyond (error < 1.5 %).
_T975 = (
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
    2.201, 2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086,
    2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
)  # fmt: skip


def _t975(df: int) -> float:
    return _T975[df - 1] if 1 <= df <= len(_T975) else 1.96


@dataclass
class _Live:
    candidate: int  # position in the candidate list
    k: int  # episode position (seeds[k])
    env: Any
    obs: np.ndarray
    total: float = 0.0
    steps: int = 0
    agreement: float = 0.0


def _served(actor: Any) -> ServedEnsemble | None:
    served = getattr(actor, "served", actor)
    return served if isinstance(served, ServedEnsemble) else None


def _seeded(strategy: str) -> bool:
    """Discrete strategies break ties from the request seed: one call per episode."""
    return get_strategy(strategy).kind == "discrete"


def _by_candidate(live: list[_Live]) -> dict[int, list[int]]:
    """Candidate position -> the positions of its live episodes."""
    groups: dict[int, list[int]] = {}
    for j, e in enumerate(live):
        groups.setdefault(e.candidate, []).append(j)
    return groups


def _actions_fused(
    served: ServedEnsemble,
    live: list[_Live],
    plans: list[ResolvedRequest],
    seeds: Sequence[int],
    clock: list[float],
) -> tuple[list[Any], list[float]]:
    """Per member set, one forward of its stack (the one the server answers those members with)
    over the live episodes of every candidate that combines it; then each candidate's combine."""
    groups = _by_candidate(live)
    by_set: dict[tuple[int, ...] | None, list[int]] = {}
    for c in groups:
        by_set.setdefault(served.stack_key(plans[c].rows), []).append(c)
    actions: list[Any] = [None] * len(live)
    agreement: list[float] = [0.0] * len(live)
    for cands in by_set.values():
        start = time.perf_counter()
        episodes = sorted(j for c in cands for j in groups[c])
        out = served.forward(np.stack([live[j].obs for j in episodes]), plans[cands[0]].rows)
        share = (time.perf_counter() - start) / len(episodes)
        column = {j: i for i, j in enumerate(episodes)}
        for c in cands:
            t0 = time.perf_counter()
            js = groups[c]
            cols = np.asarray([column[j] for j in js])
            part = MemberOutputs(*(None if f is None else f[:, cols] for f in out))  # type: ignore[arg-type]
            # each episode's own request seed: one combine for all, each row as if alone
            row_seeds = [request_seed(seeds[live[j].k], live[j].steps) for j in js]
            combined = served.combine(part, plans[c], row_seeds=row_seeds)
            for i, j in enumerate(js):
                actions[j] = combined.actions[i]
                agreement[j] = float(combined.agreement[i])
            clock[c] += time.perf_counter() - t0 + share * len(js)
    return actions, agreement


def _actions_remote(
    actor: Any,
    live: list[_Live],
    candidates: Sequence[Candidate],
    seeded: Sequence[bool],
    seeds: Sequence[int],
    clock: list[float],
    answered: list[tuple[str, list[int]] | None],
) -> tuple[list[Any], list[float]]:
    """One ``act_batch`` per candidate (per episode for the ``seeded`` ones) over the live ones."""
    actions: list[Any] = [None] * len(live)
    agreement: list[float] = [0.0] * len(live)
    for c, js in _by_candidate(live).items():
        t0 = time.perf_counter()
        cand = candidates[c]
        for call in [[j] for j in js] if seeded[c] else [js]:
            first = live[call[0]]
            result = actor.act_batch(
                np.stack([live[j].obs for j in call]),
                strategy=cand.strategy,
                members=None if cand.members is None else list(cand.members),
                seed=request_seed(seeds[first.k], first.steps),
            )
            answered[c] = (result.strategy, list(result.members))
            for i, j in enumerate(call):
                actions[j] = result.actions[i]
                agreement[j] = float(result.agreement[i])
        clock[c] += time.perf_counter() - t0
    return actions, agreement


@own_random_streams()  # its draws never shift a training run's (seerl.random_streams)
def play(
    actor: Any,
    env_spec: dict,
    candidates: Sequence[Candidate],
    seeds: Sequence[int],
    *,
    max_episode_steps: int | None = None,
    in_flight: int = 32,
    env_factory: Callable[[dict], Any] | None = None,
    progress: bool = False,
    desc: str = "episodes",
) -> list[Episodes]:
    """Play ``len(seeds)`` greedy episodes of every candidate; one :class:`Episodes` each.

    Args:
        actor: a ``ServedEnsemble`` (one fused forward per step for all episodes in flight), or
            anything with ``act_batch`` and the act options (a ``SeerlClient``).
        env_spec: the bundle's env spec (``seerl.envspec``); each episode gets its own env.
        candidates: the policies to play; a candidate's members must be loaded by the actor.
        seeds: reset seeds, shared by every candidate (paired episodes).
        max_episode_steps: stop an episode after this many steps (default: the env's limit).
        in_flight: episodes stepped side by side.
        env_factory: builds one env from ``env_spec`` (default ``seerl.envspec.make_env``).
        progress: a tqdm bar over the episodes (stderr, only on a terminal).
    """
    if not candidates:
        raise ValueError("no candidates to play")
    if in_flight < 1:
        raise ValueError(f"in_flight must be >= 1, got {in_flight}")
    if max_episode_steps is not None and max_episode_steps < 1:
        raise ValueError(f"max_episode_steps must be >= 1, got {max_episode_steps}")
    factory = env_factory or make_env
    seeds = [int(s) for s in seeds]
    served = _served(actor)
    plans: list[ResolvedRequest] = []  # each candidate resolved once, before any episode
    seeded: list[bool] = []  # another actor's: whether a candidate's ties draw from the seed
    answered: list[tuple[str, list[int]] | None] = [None] * len(candidates)
    if served is not None:
        plans = [served.resolve(c.strategy, c.members) for c in candidates]
        answered = [(p.name, list(p.members)) for p in plans]
    else:  # the actor resolves each request itself
        seeded = [c.strategy is None or _seeded(c.strategy) for c in candidates]
    results = [Episodes(c, list(seeds)) for c in candidates]
    done: list[dict[int, tuple[float, int, float]]] = [{} for _ in candidates]
    clock = [0.0] * len(candidates)
    queue = [(c, k) for k in range(len(seeds)) for c in range(len(candidates))]
    queue.reverse()  # pop() from the end: episode 0 of every candidate first
    live: list[_Live] = []
    spare: list[Any] = []
    from tqdm import tqdm

    bar = tqdm(
        total=len(queue), desc=desc, unit="ep", disable=None if progress else True, leave=False
    )
    try:
        while queue or live:
            while queue and len(live) < in_flight:
                c, k = queue.pop()
                t0 = time.perf_counter()
                env = spare.pop() if spare else factory(env_spec)
                obs, _ = env.reset(seed=seeds[k])
                clock[c] += time.perf_counter() - t0
                live.append(_Live(c, k, env, np.asarray(obs)))
            if served is not None:
                actions, agreement = _actions_fused(served, live, plans, seeds, clock)
            else:
                actions, agreement = _actions_remote(
                    actor, live, candidates, seeded, seeds, clock, answered
                )
            still = []
            for e, action, agree in zip(live, actions, agreement, strict=True):
                t0 = time.perf_counter()
                discrete = np.asarray(action).dtype.kind in "iu"
                obs, reward, terminated, truncated, _ = e.env.step(
                    int(action) if discrete else np.asarray(action)
                )
                clock[e.candidate] += time.perf_counter() - t0
                e.total += float(reward)
                e.steps += 1
                e.agreement += agree
                capped = max_episode_steps is not None and e.steps >= max_episode_steps
                if terminated or truncated or capped:
                    done[e.candidate][e.k] = (e.total, e.steps, e.agreement / e.steps)
                    spare.append(e.env)
                    bar.update(1)
                else:
                    e.obs = np.asarray(obs)
                    still.append(e)
            live = still
    finally:
        bar.close()
        for e in live:
            spare.append(e.env)
        for env in spare:
            env.close()
    for c, result in enumerate(results):
        for k in range(len(seeds)):
            total, steps, agree = done[c][k]
            result.returns.append(total)
            result.lengths.append(steps)
            result.agreements.append(agree)
        result.seconds = clock[c]
        answer = answered[c]
        if answer is not None:
            result.strategy, result.members = answer[0], list(answer[1])
    return results
