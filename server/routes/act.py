"""The transports of /act, POST /act and WS /act/ws: bytes in, :func:`server.act.run_act`, bytes out.

POST /act is answered by :class:`ActFastPath`, a plain ASGI layer ahead of FastAPI's router:
routing, the Request object and the exception-handler machinery cost more than the ensemble's
forward does for small MLPs (benchmarks/serve_bench.py). It is the one HTTP path; its OpenAPI
operation is generated (``server.openapi.act_operation``). The WebSocket calls the same
:func:`handle_act` once per message, with the same limits (its errors are messages in the
frame's codec).
"""

from __future__ import annotations

import logging
from collections.abc import Awaitable, Callable
from typing import Any

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from seerl.wire import JSON, MSGPACK, CodecError, decode_object, encode, error_body, media_type
from server.act import run_act
from server.episodes import EpisodeSession
from server.errors import ApiError
from server.frame_stack import Declared, SessionFrames
from server.limits import ActLimits, ASGIApp, Receive, Scope, Send, send_response
from server.state import ServerState, check_api_key, current_bundle

log = logging.getLogger("seerl.server")
router = APIRouter(tags=["act"])


async def handle_act(
    state: ServerState,
    api_key: str | None,
    content_type: str | None,
    raw: bytes,
    transport: str = "http",
    limits: ActLimits | None = None,
    prepare: Callable[[Any], Awaitable[dict[str, Any] | Declared]] | None = None,
    client: str = "",
) -> tuple[int, bytes, str, dict[str, str] | None]:
    """The one /act path: (status, body, content type, extra headers); never raises.

    Every entry point calls it: the fast path with ``transport="http"``,
    the WebSocket once per message with ``transport="ws"`` and its ``limits``. HTTP requests met
    the body-size and concurrency limits in the middleware, before their body was read; a message
    meets the same checks (:class:`server.limits.ActLimits`) here. The batch-size and value limits
    are :func:`server.act.parse_act`'s, the same for all.

    Over HTTP errors are JSON {detail, status}, as every other error of the app; over the
    WebSocket they are the same map in the message's own codec. An unexpected error is a 500
    without internals (and logged). ``prepare`` turns a WebSocket message into the body to act
    on (a session's frame stack, ``server.frame_stack``), or into the answer it gets instead.
    """
    try:
        check_api_key(state, api_key)
        codec = media_type(content_type)
        if limits is None:  # HTTP: admitted by the middleware
            result = await run_act(state, decode_object(raw, codec), transport, client)
        else:
            refusal = limits.body_refusal(len(raw), transport) or limits.busy_refusal(transport)
            if refusal is not None:
                raise refusal
            limits.in_flight.act += 1
            try:
                payload = decode_object(raw, codec)
                if prepare is not None:
                    prepared = await prepare(payload)
                    if isinstance(prepared, Declared):
                        return 200, encode(prepared.payload, codec), codec, None
                    payload = prepared
                result = await run_act(state, payload, transport, client)
            finally:
                limits.in_flight.act -= 1
        return 200, encode(result, codec), codec, None
    except ApiError as exc:
        return _error(transport, content_type, exc.status, exc.detail, exc.headers)
    except CodecError as exc:
        return _error(transport, content_type, exc.status, str(exc), None)
    except Exception:
        where = "in /act/ws" if transport == "ws" else "on POST /act"
        log.exception("unexpected error %s", where)
        return _error(transport, content_type, 500, "internal server error", None)


def _error(
    transport: str,
    content_type: str | None,
    status: int,
    detail: str,
    headers: dict[str, str] | None,
) -> tuple[int, bytes, str, dict[str, str] | None]:
    # a WebSocket message answers in its own codec (set by the frame type); HTTP errors are JSON
    codec = MSGPACK if transport == "ws" and content_type == MSGPACK else JSON
    return status, error_body(status, detail, codec), codec, headers


class ActFastPath:
    """Answers POST /act over plain ASGI; everything else goes on to the FastAPI app.

    Sits inside :class:`server.limits.LimitsMiddleware`, so the body limit, the concurrency limit
    and the in-flight count (graceful shutdown) apply to it as to every route.
    """

    def __init__(self, app: ASGIApp, state: ServerState) -> None:
        self.app = app
        self.state = state

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["path"] != "/act":
            await self.app(scope, receive, send)
            return
        if scope["method"] != "POST":
            detail = f"method {scope['method']} not allowed on /act; send POST"
            await send_response(send, 405, error_body(405, detail), JSON, {"allow": "POST"})
            return
        api_key = content_type = None
        for name, value in scope["headers"]:  # ASGI header names are lower-case bytes
            if name == b"content-type" and content_type is None:
                content_type = value.decode("latin-1")
            elif name == b"x-api-key" and api_key is None:
                api_key = value.decode("latin-1")
        chunks = []
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return  # the client went away before its body arrived
            chunks.append(message.get("body", b""))
            if not message.get("more_body", False):
                break
        peer = scope.get("client")
        status, body, codec, headers = await handle_act(
            self.state, api_key, content_type, b"".join(chunks), client=peer[0] if peer else ""
        )
        await send_response(send, status, body, codec, headers)


@router.websocket("/act/ws")
async def act_ws(websocket: WebSocket) -> None:
    """The /act request/response per message: text frames are JSON, binary frames msgpack.

    A bad message gets an error message ({detail, status}) and the connection stays open. A
    session may declare ``{"frame_stack": k}`` and then send one frame per message, ``"reset":
    true`` at an episode's start (``server.frame_stack``).
    """
    state: ServerState = websocket.app.state.seerl
    given = websocket.headers.get("x-api-key") or websocket.query_params.get("api_key")
    try:
        check_api_key(state, given)
    except ApiError:
        await websocket.close(code=1008, reason="missing or wrong API key (X-API-Key header)")
        return
    await websocket.accept()
    settings = state.settings
    limits = ActLimits(
        max_body_bytes=settings.max_body_bytes,
        max_concurrency=settings.max_concurrency,
        retry_after_s=settings.retry_after_s,
        in_flight=state.in_flight,
    )
    frames = SessionFrames()
    client = websocket.client.host if websocket.client else ""
    session = EpisodeSession(state, websocket.headers.get("authorization"), client)

    async def prepare(payload: Any) -> dict[str, Any] | Declared:
        loaded = current_bundle(state)
        prepared = frames.prepare(payload, loaded)
        if isinstance(prepared, Declared):
            return prepared
        return await session.prepare(prepared, loaded)

    try:
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return
            data, text = message.get("bytes"), message.get("text")
            codec = MSGPACK if data is not None else JSON
            raw = data if data is not None else (text or "").encode()
            _, body, _, _ = await handle_act(
                state, given, codec, raw, "ws", limits, prepare, client
            )
            if codec == MSGPACK:
                await websocket.send_bytes(body)
            else:
                await websocket.send_text(body.decode())
    except WebSocketDisconnect:
        return
    finally:
        await session.close()
