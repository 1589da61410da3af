"""WebSocket sessions on ``/act/ws``: one connection for a whole episode, same messages as /act."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from clients.wire import (
    API_KEY_HEADER,
    ActBatchResult,
    ActOptions,
    ActResult,
    SeerlError,
    SeerlUnavailable,
    _Base,
    act_body,
    error_message,
    parse_answer,
)
from seerl.wire import decode, encode

if TYPE_CHECKING:
    from typing import Unpack


def _ws_uri(client: _Base) -> tuple[str, dict[str, str]]:
    uri = "ws" + client.url[len("http") :] + "/act/ws"
    return uri, {k: v for k, v in client.headers.items() if k == API_KEY_HEADER}


def _answer(reply: str | bytes, batched: bool) -> ActResult | ActBatchResult:
    payload = decode(reply, "json" if isinstance(reply, str) else "msgpack", copy=True)
    return parse_answer(payload, batched=batched)


def _declared(reply: str | bytes) -> dict:
    """The server's answer to a frame-stack declaration; its refusal as a SeerlError."""
    payload = decode(reply, "json" if isinstance(reply, str) else "msgpack", copy=True)
    if not isinstance(payload, dict) or "frame_stack" not in payload:
        status = payload.get("status") if isinstance(payload, dict) else None
        raise SeerlError(error_message(payload), int(status) if status else None, payload)
    return payload


class ActSession:
    """``act``/``act_batch`` over one WebSocket connection; same messages as POST /act."""

    def __init__(self, client: _Base) -> None:
        from websockets.exceptions import InvalidHandshake, InvalidURI
        from websockets.sync.client import connect

        self.client = client
        uri, headers = _ws_uri(client)
        self.codec = client.codec
        try:
            self._ws = connect(
                uri, additional_headers=headers, open_timeout=client.timeout, max_size=None
            )
        except (OSError, TimeoutError, InvalidHandshake, InvalidURI) as exc:
            raise SeerlUnavailable(f"cannot open WebSocket {uri}: {exc}") from exc
        self.timeout = client.timeout

    def _send(self, body: dict) -> str | bytes:
        from websockets.exceptions import ConnectionClosed

        data = encode(body, self.codec)
        try:
            self._ws.send(data.decode() if self.codec == "json" else data)
            return self._ws.recv(timeout=self.timeout)
        except ConnectionClosed as exc:
            raise SeerlUnavailable(f"WebSocket closed by the server: {exc}") from exc

    def _roundtrip(self, body: dict, batched: bool) -> ActResult | ActBatchResult:
        return _answer(self._send(body), batched)

    def info(self) -> dict:
        """GET /info over the session's HTTP client (a sync client only)."""
        return self.client.info()  # type: ignore[attr-defined]

    def frame_stack(self, k: int | None) -> dict:
        """Let the server stack the last ``k`` frames (the bundle's env spec's stack size): from
        now on :meth:`act` sends one frame, with ``reset=True`` at an episode's start. None turns
        it off. Returns the server's answer ({frame_stack, frame_shape, padding, bundle})."""
        return _declared(self._send({"frame_stack": k}))

    def act(
        self, observation: Any, *, reset: bool = False, **opts: Unpack[ActOptions]
    ) -> ActResult:
        """One observation, or one frame after :meth:`frame_stack` (``reset``: a new episode)."""
        body = act_body("observation", observation, **opts)
        if reset:
            body["reset"] = True
        return self._roundtrip(body, False)  # type: ignore[return-value]

    def act_batch(self, observations: Any, **opts: Unpack[ActOptions]) -> ActBatchResult:
        return self._roundtrip(act_body("observations", observations, **opts), True)  # type: ignore[return-value]

    def close(self) -> None:
        self._ws.close()


class AsyncActSession:
    """The asyncio twin of :class:`ActSession`: ``async with client.session() as ws: await ws.act(o)``."""

    def __init__(self, client: _Base) -> None:
        self.client = client
        self.codec = client.codec
        self.timeout = client.timeout
        self._ws: Any = None

    async def __aenter__(self) -> AsyncActSession:
        import asyncio

        from websockets.asyncio.client import connect
        from websockets.exceptions import InvalidHandshake, InvalidURI

        uri, headers = _ws_uri(self.client)
        try:
            self._ws = await asyncio.wait_for(
                connect(uri, additional_headers=headers, max_size=None), self.timeout
            )
        except (OSError, TimeoutError, InvalidHandshake, InvalidURI) as exc:
            raise SeerlUnavailable(f"cannot open WebSocket {uri}: {exc}") from exc
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def _send(self, body: dict) -> str | bytes:
        import asyncio

        from websockets.exceptions import ConnectionClosed

        data = encode(body, self.codec)
        try:
            await self._ws.send(data.decode() if self.codec == "json" else data)
            return await asyncio.wait_for(self._ws.recv(), self.timeout)
        except ConnectionClosed as exc:
            raise SeerlUnavailable(f"WebSocket closed by the server: {exc}") from exc

    async def _roundtrip(self, body: dict, batched: bool) -> ActResult | ActBatchResult:
        return _answer(await self._send(body), batched)

    async def frame_stack(self, k: int | None) -> dict:
        """As :meth:`ActSession.frame_stack`."""
        return _declared(await self._send({"frame_stack": k}))

    async def act(
        self, observation: Any, *, reset: bool = False, **opts: Unpack[ActOptions]
    ) -> ActResult:
        body = act_body("observation", observation, **opts)
        if reset:
            body["reset"] = True
        return await self._roundtrip(body, False)  # type: ignore[return-value]

    async def act_batch(self, observations: Any, **opts: Unpack[ActOptions]) -> ActBatchResult:
        return await self._roundtrip(act_body("observations", observations, **opts), True)  # type: ignore[return-value]

    async def close(self) -> None:
        if self._ws is not None:
            await self._ws.close()
