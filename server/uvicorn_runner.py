"""Run the app under uvicorn, with a SIGTERM drain that cuts no request already sent (docs/architecture.md).

On SIGTERM uvicorn closes every keep-alive connection that sits between two requests. A request
the client has already sent, but that the event loop has not read yet because it was busy with
other requests, is then still in the socket's receive buffer, and closing the socket resets it:
the client gets "connection reset" for a request sent before the signal (tests/reliability saw 19
of 32 in flight cut at 32 connections). :class:`DrainingServer` starts uvicorn's shutdown only
after the loop has polled its sockets once more after the signal: every request sent before it
has then been read, and uvicorn lets each one finish (it only turns keep-alive off for them).
"""

from __future__ import annotations

import asyncio
import math
import signal
import socket
from types import FrameType
from typing import Any

import uvicorn

from server.settings import ServerSettings

STARTUP_FAILURE = 3  # uvicorn's exit status when the lifespan (bundle load) fails


class DrainingServer(uvicorn.Server):
    """uvicorn's server; SIGTERM waits one more socket poll, and a drained stop exits 0."""

    _loop: asyncio.AbstractEventLoop | None = None

    async def serve(self, sockets: list[socket.socket] | None = None) -> None:
        self._loop = asyncio.get_running_loop()
        await super().serve(sockets)

    def handle_exit(self, sig: int, frame: FrameType | None) -> None:
        loop = self._loop
        if sig != signal.SIGTERM or self.should_exit or loop is None or loop.is_closed():
            super().handle_exit(sig, frame)
            return
        # A timer armed from a callback fires one loop iteration later at the earliest, and in
        # that iteration the socket reads (found by its poll) run before the timers. SIGTERM is
        # not recorded for uvicorn to re-raise: after a drained stop the process exits 0, not
        # "killed by SIGTERM".
        loop.call_soon_threadsafe(loop.call_later, 0.0, self._begin_exit)

    def _begin_exit(self) -> None:
        self.should_exit = True


def run_uvicorn(settings: ServerSettings) -> None:
    """Serve ``server.app:create_app`` with ``settings`` (exit 3 when the bundle fails to load)."""
    options: dict[str, Any] = dict(
        factory=True,
        host=settings.host,
        port=settings.port,
        workers=settings.workers,
        lifespan="on",
        ws_max_size=settings.max_body_bytes + 64 * 1024,
        # ceil, not int: a grace of 0.5 s must not become 0, which uvicorn reads as "no limit"
        timeout_graceful_shutdown=math.ceil(settings.drain_timeout_s) or None,
        access_log=settings.access_log,
        log_level=settings.log_level,
    )
    if settings.workers > 1:  # uvicorn's supervisor builds its own servers in the workers
        uvicorn.run("server.app:create_app", **options)
        return
    server = DrainingServer(uvicorn.Config("server.app:create_app", **options))
    server.run()
    if not server.started:
        raise SystemExit(STARTUP_FAILURE)
