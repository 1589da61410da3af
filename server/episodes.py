"""Reported returns: ``POST /episodes/{id}`` and the WebSocket session's episodes.

Both end in :meth:`server.auto.AutoState.report` after the same checks: the feedback token
(``Authorization: Bearer``, distinct from the admin token), the per-client rate limit, and a
return that is a finite number within the bundle's bound. A WebSocket session is its own episode:
its ``auto`` messages carry the session's id (sent back in every answer as ``episode``), a message
``{"episode_end": {"return": R, "length": L}}`` reports it, and the next ``auto`` message opens a
new one; a session that closes mid-episode expires it, so it stops counting as in flight.
"""

from __future__ import annotations

import asyncio
import uuid
from typing import Any

from seerl.served import ServedEnsemble
from server.act import asks_for_auto
from server.auto import AutoState, RateLimit
from server.errors import ApiError
from server.frame_stack import Declared
from server.state import ServerState, auto_state, check_bearer

EPISODE_END = "episode_end"


def check_feedback_token(state: ServerState, authorization: str | None) -> None:
    """ApiError 401/403 unless ``authorization`` is ``Bearer <the feedback token>``."""
    expected = state.settings.feedback_token_bytes()
    if expected is None:
        raise ApiError(403, "this server takes no reports: start it with --feedback-token TOKEN")
    check_bearer(
        authorization,
        expected,
        needs="reporting a return needs 'Authorization: Bearer <feedback token>'",
        wrong="wrong feedback token",
    )


def check_rate(state: ServerState, client: str) -> None:
    """ApiError 429 (with Retry-After) when ``client`` reports faster than the server allows."""
    if state.report_limit is None:
        state.report_limit = RateLimit(state.settings.auto_reports_per_minute)
    wait = state.report_limit.take(client)
    if wait is not None:
        raise ApiError(
            429,
            f"too many reports from {client or 'this client'}: at most "
            f"{state.settings.auto_reports_per_minute:g} a minute",
            {"Retry-After": str(max(1, round(wait)))},
        )


def _find(state: ServerState, loaded: ServedEnsemble, episode: str) -> AutoState:
    """The bandit holding ``episode``: the current bundle's, else the one that opened it."""
    auto = auto_state(state, loaded)
    if episode in auto.episodes or state.episode_log is None:
        return auto
    for bundle in state.episode_log.episode_bundles(episode):
        if bundle in state.autos:
            return state.autos[bundle]
    return auto  # its report says why it is unknown


async def report_episode(
    state: ServerState,
    loaded: ServedEnsemble,
    episode: str,
    body: Any,
    *,
    authorization: str | None,
    client: str,
) -> dict[str, Any]:
    """Check and record one report; the acknowledgement, sent once it is committed."""
    check_feedback_token(state, authorization)
    check_rate(state, client)
    if not isinstance(body, dict) or set(body) - {"return", "length"} or "return" not in body:
        raise ApiError(
            422,
            'a report is {"return": R, "length": L}: the episode\'s undiscounted return and its '
            f"number of steps; got {body!r:.120}",
        )
    auto = _find(state, loaded, episode)
    candidate = await asyncio.to_thread(
        auto.report, episode, body["return"], body.get("length"), client
    )
    return {
        "episode": episode,
        "candidate": candidate.name,
        "return": float(body["return"]),
        "length": int(body["length"]),
        "bundle": auto.bundle,
        "recorded": True,
    }


class EpisodeSession:
    """The episodes of one WebSocket session (see the module docstring)."""

    def __init__(self, state: ServerState, authorization: str | None, client: str) -> None:
        self.state = state
        self.authorization = authorization
        self.client = client
        self.episode = self._new_id()
        self.opened_on: AutoState | None = None  # the bandit the current episode is open on

    @staticmethod
    def _new_id() -> str:
        return f"ws-{uuid.uuid4().hex}"

    async def prepare(self, payload: Any, loaded: ServedEnsemble) -> dict[str, Any] | Declared:
        """An ``episode_end`` message is answered here; an ``auto`` message gets the session's
        episode; anything else passes as it is."""
        if not isinstance(payload, dict):
            return payload
        if EPISODE_END in payload:
            if set(payload) != {EPISODE_END}:
                raise ApiError(422, f"an {EPISODE_END!r} message carries nothing else")
            if self.opened_on is None:
                raise ApiError(404, "this session has no open episode: its auto messages open one")
            ack = await report_episode(
                self.state, loaded, self.episode, payload[EPISODE_END],
                authorization=self.authorization, client=self.client,
            )  # fmt: skip
            self.episode, self.opened_on = self._new_id(), None
            return Declared(ack)
        if "episode" in payload or not asks_for_auto(
            {**payload, "episode": self.episode}, self.state.settings.default_answer
        ):
            return payload
        self.opened_on = auto_state(self.state, loaded)  # run_act opens it on this bandit
        return {**payload, "episode": self.episode}

    async def close(self) -> None:
        """The session ended: an open, unreported episode will never report."""
        if self.opened_on is not None:
            await asyncio.to_thread(self.opened_on.end_unreported, self.episode)
            self.opened_on = None
