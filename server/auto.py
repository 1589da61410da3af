"""``strategy: "auto"``: the default answer learns from the returns its clients report.

The unit of evidence is the episode. A client opens one by sending an ``episode`` id in its
``/act`` body (a WebSocket session is its own episode); the first request assigns the episode one
candidate of the bundle's decision table (``trainer.selection.decision``: each strategy over the
selected members, each snapshot, the weight average) for its whole length, and every answer names
it. At the end the client reports ``{"return": R, "length": L}`` (``POST /episodes/{id}``, or an
``episode_end`` message on the socket) with the feedback token. Which candidate a new episode gets
is :class:`seerl.bandit.ConservativeBandit`'s choice: the decision's D + F episodes are its prior,
and over every episode served its cumulative return stays >= (1 - alpha) x that of always serving
the decision's winner (Wu et al. 2016). Requests that name a strategy or members are served as
asked and never count.

State lives in :class:`server.episode_log.EpisodeLog` (SQLite, WAL), keyed by bundle id: each
report is committed before it is acknowledged, every process that shares the directory (uvicorn
workers, Ray Serve replicas on one machine) applies the same events, and a new bundle starts from
its own decision's prior.
"""

from __future__ import annotations

import math
import re
import threading
import time
import uuid
from dataclasses import dataclass, field
from typing import Any

from seerl.arm_stats import decision_priors
from seerl.bandit import ArmPrior, ConservativeBandit
from seerl.served import ServedEnsemble
from server.episode_log import AlreadyReported, EpisodeLog, UnknownEpisode
from server.errors import ApiError

AUTO = "auto"
EPISODE_PATTERN = r"^[A-Za-z0-9._:-]{1,64}$"
_EPISODE = re.compile(EPISODE_PATTERN)
MAX_LENGTH = 10**9  # agent steps in one reported episode
SWEEP_EVERY_S = 30.0  # how often a process expires stale open episodes


def check_episode_id(value: Any) -> str:
    """An episode id as sent; ApiError(422) saying what an id is otherwise."""
    if not isinstance(value, str) or not _EPISODE.match(value):
        raise ApiError(
            422,
            "episode must be a string of 1 to 64 characters from A-Z a-z 0-9 . _ : - (one id per "
            f"episode, e.g. a UUID); got {value!r:.80}",
        )
    return value


@dataclass(frozen=True)
class AutoCandidate:
    """One row of the decision table the bandit allocates episodes to."""

    index: int
    name: str
    kind: str
    strategy: str
    members: tuple[int, ...]


def decision_table(loaded: ServedEnsemble) -> tuple[list[AutoCandidate], list[ArmPrior], int]:
    """The candidates ``auto`` can serve from ``loaded`` (those whose members are all loaded),
    their priors and the winner's position; ApiError(422) when the bundle cannot serve ``auto``."""
    selection = loaded.bundle.selection or {}
    decision = selection.get("decision") or loaded.bundle.manifest.get("decision")
    if not isinstance(decision, dict) or not decision.get("candidates"):
        raise ApiError(
            422,
            "strategy 'auto' needs the bundle's decision table, and this bundle has none: "
            "rebuild it with `seerl select RUN_DIR --decide-episodes D` (D >= 1)",
        )
    loaded_members = set(loaded.member_indices)
    candidates: list[AutoCandidate] = []
    priors: list[ArmPrior] = []
    for row, prior in decision_priors(decision):
        members = tuple(int(m) for m in row["members"])
        if not set(members) <= loaded_members or row["strategy"] not in loaded.strategies:
            continue
        candidates.append(
            AutoCandidate(len(candidates), str(row["name"]), str(row["kind"]), row["strategy"],
                          members)
        )  # fmt: skip
        priors.append(prior)
    winner = decision.get("winner", {}).get("name")
    names = [c.name for c in candidates]
    if winner not in names:
        raise ApiError(
            422,
            f"strategy 'auto' needs the decision's winner {winner!r} loaded; this server loaded "
            f"members {list(loaded.member_indices)}: serve it with --members all",
        )
    return candidates, priors, names.index(winner)


@dataclass
class RateLimit:
    """Reports per client: a token bucket of ``per_minute`` tokens, refilled continuously."""

    per_minute: float
    _buckets: dict[str, tuple[float, float]] = field(default_factory=dict)  # client -> (tokens, t)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def take(self, client: str) -> float | None:
        """None when ``client`` may report now; else the seconds until it may."""
        now = time.monotonic()
        with self._lock:
            tokens, then = self._buckets.get(client, (self.per_minute, now))
            tokens = min(self.per_minute, tokens + (now - then) * self.per_minute / 60.0)
            if tokens < 1.0:
                self._buckets[client] = (tokens, now)
                return (1.0 - tokens) * 60.0 / self.per_minute
            if len(self._buckets) > 100_000:  # many clients: forget the full buckets
                self._buckets = {k: v for k, v in self._buckets.items() if v[0] < self.per_minute}
            self._buckets[client] = (tokens - 1.0, now)
            return None


class AutoState:
    """The bandit of one bundle, kept in step with the shared event log."""

    def __init__(
        self,
        loaded: ServedEnsemble,
        log: EpisodeLog,
        *,
        alpha: float,
        rank_by: str,
        ttl_s: float,
        floor: float | str | None = "worst",
        return_bound: float | None,
        seed: int | None = None,
    ) -> None:
        self.bundle = loaded.id
        self.candidates, priors, baseline = decision_table(loaded)
        self.by_name = {c.name: c for c in self.candidates}
        self.bandit = ConservativeBandit(
            priors, baseline, alpha=alpha, rank_by=rank_by, seed=seed, floor=floor
        )
        self.log = log
        self.ttl_s = ttl_s
        self.origin = uuid.uuid4().hex  # this process, in the events it writes
        # |return| a report may claim: given, else 10x the largest the decision saw (a typo'd
        # or forged 1e30 must not swamp the means)
        seen = [abs(p.mean) + 3.0 * p.std for p in priors]
        self.return_bound = return_bound or 10.0 * max(1.0, *seen)
        self.episodes: dict[str, str] = {}  # open episode -> its candidate's name
        self._seq = 0
        self._lock = threading.Lock()
        self._last_sweep = 0.0
        self.sync()

    @property
    def winner(self) -> AutoCandidate:
        return self.candidates[self.bandit.state()["baseline"]]

    def sync(self) -> None:
        """Apply the log's events this process has not seen (other processes', or a restart's)."""
        with self._lock:
            for event in self.log.events_since(self.bundle, self._seq):
                self._seq = event.seq
                candidate = self.by_name.get(event.candidate)
                if candidate is None:  # a candidate this server did not load
                    continue
                mine = event.origin == self.origin
                if event.kind == "open":
                    self.episodes[event.episode] = event.candidate
                    if not mine:
                        self.bandit.begin(candidate.index)
                elif event.kind == "report":
                    self.episodes.pop(event.episode, None)
                    # by client: one that floods or lies counts like one typical client
                    self.bandit.report(
                        candidate.index, float(event.value or 0.0), client=event.client
                    )
                else:  # expire
                    self.episodes.pop(event.episode, None)
                    self.bandit.cancel(candidate.index)

    def _sweep(self) -> None:
        now = time.monotonic()
        if now - self._last_sweep >= SWEEP_EVERY_S:
            self._last_sweep = now
            self.log.expire_older(self.bundle, self.ttl_s, origin=self.origin)

    def assign(self, episode: str, client: str) -> AutoCandidate:
        """The candidate of ``episode``: the one it was assigned, or a new assignment."""
        known = self.episodes.get(episode)
        if known is not None:
            return self.by_name[known]
        self._sweep()
        self.sync()  # another process may have opened it, or reported in the meantime
        known = self.episodes.get(episode)
        if known is not None:
            return self.by_name[known]
        with self._lock:
            choice = self.candidates[self.bandit.choose()]
        name = self.log.open(self.bundle, episode, choice.name, client=client, origin=self.origin)
        if name != choice.name:  # another process opened it first: its assignment holds
            with self._lock:
                self.bandit.cancel(choice.index)
        self.sync()
        return self.by_name[name]

    def report(self, episode: str, value: Any, length: Any, client: str) -> AutoCandidate:
        """Record one episode's return; ApiError 404 / 409 / 422 for what cannot be recorded."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ApiError(422, f"return must be a number; got {value!r:.80}")
        if not math.isfinite(value) or abs(value) > self.return_bound:
            raise ApiError(
                422,
                f"return must be finite and within +-{self.return_bound:g} for this bundle (10x "
                f"the largest its decision measured); got {value!r:.80}",
            )
        if isinstance(length, bool) or not isinstance(length, int) or not 1 <= length <= MAX_LENGTH:
            raise ApiError(
                422, f"length must be an integer number of steps in [1, {MAX_LENGTH}]; got "
                f"{length!r:.80}"
            )  # fmt: skip
        try:
            name = self.log.report(
                self.bundle, episode, float(value), int(length), client=client,
                origin=self.origin, ttl_s=self.ttl_s,
            )  # fmt: skip
        except AlreadyReported:
            raise ApiError(409, f"episode {episode!r} has reported its return already") from None
        except UnknownEpisode:
            raise ApiError(
                404,
                f"no open episode {episode!r} on bundle {self.bundle}: never opened by an /act "
                f"request under strategy 'auto', or expired ({self.ttl_s:g} s after it opened)",
            ) from None
        self.sync()
        return self.by_name[name]

    def end_unreported(self, episode: str) -> None:
        """An episode that will never report (its WebSocket closed): no longer in flight."""
        if self.log.expire(self.bundle, episode, origin=self.origin):
            self.sync()

    def state(self) -> dict[str, Any]:
        """The bandit's table with the candidates' names: what /info, /stats and the page show."""
        self.sync()
        with self._lock:
            state = self.bandit.state()
        for arm, candidate in zip(state["arms"], self.candidates, strict=True):
            arm.update(name=candidate.name, kind=candidate.kind, strategy=candidate.strategy,
                       members=list(candidate.members))  # fmt: skip
        state["bundle"] = self.bundle
        state["return_bound"] = self.return_bound
        state["episode_ttl_s"] = self.ttl_s
        return state
