"""The durable record of ``auto`` episodes: an append-only event log in SQLite (WAL).

One row per event of an episode: ``open`` (the candidate it was assigned), ``report`` (its return
and length, as the client reported it) and ``expire`` (it never reported in time). The log is the
one truth every process serving the same state directory shares (uvicorn workers, Ray Serve
replicas on one machine): each keeps its bandit in step by applying the events it has not seen
yet (:meth:`EpisodeLog.events_since`), so a restart is the same replay from the first event.

A unique index on (bundle, episode, kind) makes "an episode is assigned once and reports once" a
property of the database, whichever process answers: a second report fails its insert. Every
write is its own transaction with ``synchronous=FULL``, committed before the caller answers, so an
acknowledged return survives the process being killed the next instant.
"""

from __future__ import annotations

import os
import sqlite3
import threading
import time
from dataclasses import dataclass
from pathlib import Path

FILE = "episodes.sqlite3"
SCHEMA = """
CREATE TABLE IF NOT EXISTS events (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    bundle TEXT NOT NULL,
    episode TEXT NOT NULL,
    kind TEXT NOT NULL CHECK (kind IN ('open', 'report', 'expire')),
    candidate TEXT NOT NULL,
    value REAL,
    length INTEGER,
    client TEXT,
    origin TEXT NOT NULL,
    at REAL NOT NULL
);
CREATE UNIQUE INDEX IF NOT EXISTS one_event_per_kind ON events (bundle, episode, kind);
CREATE INDEX IF NOT EXISTS by_bundle ON events (bundle, seq);
"""


@dataclass(frozen=True)
class Event:
    seq: int
    episode: str
    kind: str  # open | report | expire
    candidate: str
    value: float | None
    length: int | None
    origin: str  # the process that wrote it
    at: float  # wall-clock seconds
    client: str  # the address of the client that opened or reported it ("" when unknown)


class UnknownEpisode(LookupError):
    """No open episode of that id (never opened, or expired)."""


class AlreadyReported(LookupError):
    """The episode has reported its return already."""


def default_state_dir() -> Path:
    """``$XDG_STATE_HOME/seerl`` (``~/.local/state/seerl``): where ``seerl serve`` keeps it."""
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "seerl"


class EpisodeLog:
    """The event log in ``directory/episodes.sqlite3``; thread-safe, one connection per log."""

    def __init__(self, directory: str | os.PathLike) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.path = self.directory / FILE
        self._lock = threading.Lock()
        # isolation_level=None: autocommit, transactions opened explicitly (BEGIN IMMEDIATE)
        self._db = sqlite3.connect(
            self.path, timeout=30.0, check_same_thread=False, isolation_level=None
        )
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.executescript(SCHEMA)

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def _kinds(self, bundle: str, episode: str) -> dict[str, tuple[str, float]]:
        rows = self._db.execute(
            "SELECT kind, candidate, at FROM events WHERE bundle = ? AND episode = ?",
            (bundle, episode),
        ).fetchall()
        return {kind: (candidate, at) for kind, candidate, at in rows}

    def open(self, bundle: str, episode: str, candidate: str, *, client: str, origin: str) -> str:
        """Record ``episode`` as assigned ``candidate``; the candidate it has when another
        process opened it first (then nothing is written)."""
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                kinds = self._kinds(bundle, episode)
                if "open" in kinds:
                    self._db.execute("COMMIT")
                    return kinds["open"][0]
                self._db.execute(
                    "INSERT INTO events (bundle, episode, kind, candidate, client, origin, at) "
                    "VALUES (?, ?, 'open', ?, ?, ?, ?)",
                    (bundle, episode, candidate, client, origin, time.time()),
                )
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            return candidate

    def report(
        self,
        bundle: str,
        episode: str,
        value: float,
        length: int,
        *,
        client: str,
        origin: str,
        ttl_s: float,
    ) -> str:
        """Record the return of an open episode; its candidate. UnknownEpisode when it was never
        opened or expired (an open one past ``ttl_s`` expires here), AlreadyReported on a second
        report. Committed (fsync) before it returns."""
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                kinds = self._kinds(bundle, episode)
                if "report" in kinds:
                    raise AlreadyReported(episode)
                if "open" not in kinds or "expire" in kinds:
                    raise UnknownEpisode(episode)
                candidate, opened = kinds["open"]
                if time.time() - opened > ttl_s:
                    self._insert_expire(bundle, episode, candidate, origin)
                    self._db.execute("COMMIT")
                    raise UnknownEpisode(episode)
                self._db.execute(
                    "INSERT INTO events (bundle, episode, kind, candidate, value, length, client, "
                    "origin, at) VALUES (?, ?, 'report', ?, ?, ?, ?, ?, ?)",
                    (bundle, episode, candidate, float(value), int(length), client, origin,
                     time.time()),
                )  # fmt: skip
                self._db.execute("COMMIT")
            except BaseException:
                if self._db.in_transaction:
                    self._db.execute("ROLLBACK")
                raise
            return candidate

    def _insert_expire(self, bundle: str, episode: str, candidate: str, origin: str) -> None:
        self._db.execute(
            "INSERT OR IGNORE INTO events (bundle, episode, kind, candidate, origin, at) "
            "VALUES (?, ?, 'expire', ?, ?, ?)",
            (bundle, episode, candidate, origin, time.time()),
        )

    def expire(self, bundle: str, episode: str, *, origin: str) -> bool:
        """End an open, unreported episode without a return (a WebSocket closed mid-episode);
        False when it is not open."""
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                kinds = self._kinds(bundle, episode)
                live = "open" in kinds and "report" not in kinds and "expire" not in kinds
                if live:
                    self._insert_expire(bundle, episode, kinds["open"][0], origin)
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            return live

    def expire_older(self, bundle: str, ttl_s: float, *, origin: str) -> int:
        """Expire every open, unreported episode of ``bundle`` opened more than ``ttl_s`` ago."""
        cutoff = time.time() - ttl_s
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                stale = self._db.execute(
                    "SELECT o.episode, o.candidate FROM events o WHERE o.bundle = ? AND "
                    "o.kind = 'open' AND o.at < ? AND NOT EXISTS (SELECT 1 FROM events e WHERE "
                    "e.bundle = o.bundle AND e.episode = o.episode AND e.kind != 'open')",
                    (bundle, cutoff),
                ).fetchall()
                for episode, candidate in stale:
                    self._insert_expire(bundle, episode, candidate, origin)
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            return len(stale)

    def episode_bundles(self, episode: str) -> list[str]:
        """The bundles that opened an episode of this id, the most recent first."""
        with self._lock:
            rows = self._db.execute(
                "SELECT bundle FROM events WHERE episode = ? AND kind = 'open' ORDER BY seq DESC",
                (episode,),
            ).fetchall()
        return [bundle for (bundle,) in rows]

    def events_since(self, bundle: str, seq: int) -> list[Event]:
        """The events of ``bundle`` after ``seq``, in order."""
        with self._lock:
            rows = self._db.execute(
                "SELECT seq, episode, kind, candidate, value, length, origin, at, "
                "COALESCE(client, '') FROM events "
                "WHERE bundle = ? AND seq > ? ORDER BY seq",
                (bundle, seq),
            ).fetchall()
        return [Event(*row) for row in rows]
