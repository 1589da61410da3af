"""Request limits as one plain ASGI middleware: body size (413), concurrency (503 + Retry-After).

FastAPI ignores Starlette's body size setting, so the body is read here, counted chunk by chunk
(a chunked body without Content-Length included), and replayed to the app only when it fits.
The same middleware counts in-flight requests, which graceful shutdown waits for.

An answer sent before the request body was read (413, 400 on a bad Content-Length, 503) closes the
connection lingeringly (RFC 9112 section 9.6): closing a socket with unread data makes the kernel
send a reset, and a client that writes its whole body before it reads (Python's http.client and
urllib) would get "connection reset" instead of the answer. So the answer goes out whole first
(a client that reads while it writes has it at once), then the rest of the body is read and
discarded for a bounded time and size, and only then does the response end and the connection
close.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any

from seerl.wire import error_body
from server.errors import ApiError
from server.metrics import ServerMetrics

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

BODY_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})
KNOWN_ROUTES = frozenset({"/act", "/act/ws", "/info", "/admin/reload", "/healthz", "/readyz"})


def route_label(path: str) -> str:
    return path if path in KNOWN_ROUTES else "other"


class InFlight:
    """Counts requests being processed: all HTTP requests, and /act work (HTTP and WS messages)."""

    def __init__(self) -> None:
        self.total = 0
        self.act = 0
        self.before_forward = 0  # act work admitted whose forward has not returned yet

    async def wait_idle(self, timeout: float) -> bool:
        """Wait until nothing is in flight (True) or ``timeout`` seconds pass (False)."""
        deadline = time.monotonic() + timeout
        while self.total > 0 or self.act > 0:
            if time.monotonic() >= deadline:
                return False
            await asyncio.sleep(0.01)
        return True


class ActLimits:
    """The body-size and concurrency limits of /act work: one implementation for every transport.

    POST requests meet them in :class:`LimitsMiddleware` before their body is read (so the answer
    can go out with a lingering close); WebSocket messages meet them per message in
    :func:`server.routes.act.handle_act`. Each check returns the refusal (an :class:`ApiError`)
    or None; ``transport`` only words the refusal as each transport always has.
    """

    def __init__(
        self, *, max_body_bytes: int, max_concurrency: int, retry_after_s: int, in_flight: InFlight
    ) -> None:
        self.max_body_bytes = max_body_bytes
        self.max_concurrency = max_concurrency
        self.retry_after_s = retry_after_s
        self.in_flight = in_flight

    def body_refusal(self, size: int, transport: str = "http") -> ApiError | None:
        """413 when ``size`` bytes are over the body limit."""
        limit = self.max_body_bytes
        if size <= limit:
            return None
        if transport == "ws":
            return ApiError(413, f"message larger than this server's limit of {limit} bytes")
        return ApiError(
            413,
            f"request body larger than this server's limit of {limit} bytes; send smaller "
            "batches (or msgpack, which is ~5x smaller than JSON for arrays)",
        )

    def busy_refusal(self, transport: str = "http") -> ApiError | None:
        """503 when ``max_concurrency`` pieces of /act work are in flight already."""
        if self.in_flight.act < self.max_concurrency:
            return None
        if transport == "ws":
            return ApiError(503, "server busy: too many requests in flight; retry")
        return ApiError(
            503,
            f"server busy: {self.max_concurrency} requests in flight; retry after "
            f"{self.retry_after_s} s",
            {"Retry-After": str(self.retry_after_s)},
        )


async def send_error(
    send: Send, status: int, detail: str, headers: dict[str, str] | None = None
) -> None:
    """A JSON error answer straight over ASGI (used before the app is reached)."""
    await send_response(send, status, error_body(status, detail), "application/json", headers)


def response_start(
    status: int, body: bytes, content_type: str, headers: dict[str, str] | None = None
) -> Message:
    """The ASGI start message of a whole response: type, length and the extra headers."""
    raw_headers = [
        (b"content-type", content_type.encode()),
        (b"content-length", str(len(body)).encode()),
    ]
    raw_headers += [(k.lower().encode(), v.encode()) for k, v in (headers or {}).items()]
    return {"type": "http.response.start", "status": status, "headers": raw_headers}


async def send_response(
    send: Send, status: int, body: bytes, content_type: str, headers: dict[str, str] | None = None
) -> None:
    """A whole response straight over ASGI: start (type, length, extra headers), then the body."""
    await send(response_start(status, body, content_type, headers))
    await send({"type": "http.response.body", "body": body})


async def discard_body(receive: Receive, *, seconds: float, max_bytes: int) -> bool:
    """Read and drop the rest of a request body, for at most ``seconds`` and ``max_bytes``.

    True when the body ended (or the client went away) within the bound, False when cut off.
    """
    loop = asyncio.get_running_loop()
    deadline = loop.time() + seconds
    left = max_bytes
    while left >= 0:
        remaining = deadline - loop.time()
        if remaining <= 0:
            return False
        try:
            message = await asyncio.wait_for(receive(), remaining)
        except TimeoutError:
            return False
        if message["type"] != "http.request" or not message.get("more_body", False):
            return True  # the body ended, or the client disconnected
        left -= len(message.get("body", b""))
    return False


async def send_early_error(
    receive: Receive,
    send: Send,
    status: int,
    detail: str,
    headers: dict[str, str] | None = None,
    *,
    linger_s: float,
    linger_max_bytes: int,
) -> None:
    """An error answered before the request body was read, then a lingering close (see above).

    The whole answer is written with ``Connection: close``, but the response is ended only after
    the unread body was discarded (``discard_body``): the server closes the connection when the
    response ends, and ASGI servers stop delivering the body from that moment.
    """
    body = error_body(status, detail)
    await send(
        response_start(status, body, "application/json", {**(headers or {}), "Connection": "close"})
    )
    await send({"type": "http.response.body", "body": body, "more_body": True})
    await discard_body(receive, seconds=linger_s, max_bytes=linger_max_bytes)
    await send({"type": "http.response.body", "body": b"", "more_body": False})


class LimitsMiddleware:
    """Body size limit for every request, concurrency limit for the ``limited`` paths."""

    def __init__(
        self,
        app: ASGIApp,
        *,
        max_body_bytes: int,
        max_concurrency: int,
        retry_after_s: int,
        in_flight: InFlight,
        metrics: ServerMetrics,
        linger_s: float = 2.0,
        linger_max_bytes: int = 64 * 1024 * 1024,
        limited: frozenset[str] = frozenset({"/act"}),
    ) -> None:
        self.app = app
        self.limits = ActLimits(
            max_body_bytes=max_body_bytes,
            max_concurrency=max_concurrency,
            retry_after_s=retry_after_s,
            in_flight=in_flight,
        )
        self.in_flight = in_flight
        self.metrics = metrics
        self.linger_s = linger_s
        self.linger_max_bytes = linger_max_bytes
        self.limited = limited

    async def _early_error(
        self,
        receive: Receive,
        send: Send,
        status: int,
        detail: str,
        headers: dict[str, str] | None = None,
    ) -> None:
        await send_early_error(
            receive,
            send,
            status,
            detail,
            headers,
            linger_s=self.linger_s,
            linger_max_bytes=self.linger_max_bytes,
        )

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path = scope.get("path", "")
        limited = path in self.limited
        busy = self.limits.busy_refusal() if limited else None
        if busy is not None:
            self.metrics.errors.labels(route=route_label(path), status="503").inc()
            await self._early_error(receive, send, busy.status, busy.detail, busy.headers)
            return
        self.in_flight.total += 1
        if limited:
            self.in_flight.act += 1
        try:
            if scope.get("method") in BODY_METHODS:
                body = await self._read_body(scope, receive, send, path)
                if body is None:
                    return
                receive = _replay(body, receive)
            await self.app(scope, receive, send)
        finally:
            self.in_flight.total -= 1
            if limited:
                self.in_flight.act -= 1

    async def _read_body(
        self, scope: Scope, receive: Receive, send: Send, path: str
    ) -> bytes | None:
        """The whole body, or None after answering 413/400 (or when the client went away)."""
        for name, value in scope.get("headers", []):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    await self._early_error(receive, send, 400, "Content-Length must be an integer")
                    return None
                too_large = self.limits.body_refusal(declared)
                if too_large is not None:
                    self.metrics.errors.labels(route=route_label(path), status="413").inc()
                    await self._early_error(receive, send, 413, too_large.detail)
                    return None
        chunks: list[bytes] = []
        size = 0
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return None
            chunk = message.get("body", b"")
            size += len(chunk)
            too_large = self.limits.body_refusal(size)
            if too_large is not None:  # a chunked body (no Content-Length) that keeps coming
                self.metrics.errors.labels(route=route_label(path), status="413").inc()
                if message.get("more_body", False):
                    await self._early_error(receive, send, 413, too_large.detail)
                else:  # the whole body is in: nothing left to linger for
                    await send_error(send, 413, too_large.detail)
                return None
            chunks.append(chunk)
            if not message.get("more_body", False):
                return b"".join(chunks)


def _replay(body: bytes, receive: Receive) -> Receive:
    sent = False

    async def replay() -> Message:
        nonlocal sent
        if not sent:
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await receive()  # later calls: disconnect detection as usual

    return replay
