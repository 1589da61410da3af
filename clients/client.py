"""Python clients of the SEERL server (docs/architecture.md): sync and async over HTTP, and a WebSocket session.

>>> with SeerlClient("http://127.0.0.1:8000", codec="msgpack") as client:
...     result = client.act(obs, strategy="average")
...     obs, reward, *_ = env.step(result.action)

Connection errors and 503 (server full or not ready) are retried with exponential backoff,
honouring ``Retry-After``; a 4xx raises :class:`SeerlError` carrying the server's status and
message (what it expected).
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

import httpx
import numpy as np

from clients.codec import CODECS, Codec, check_codec, decode_response, encode

# The answers and the options are the core's, so the in-process ensemble and the server agree.
from seerl.served import ActBatchResult, ActOptions, ActResult, act_options

if TYPE_CHECKING:
    from typing import Unpack

    from clients.graph import LocalGraphs
    from clients.session import ActSession, AsyncActSession

RETRY_STATUS = 503
API_KEY_HEADER = "x-api-key"
MAX_BACKOFF_S = 5.0
EXPORT_TIMEOUT_S = 120.0  # GET /model.onnx: the server exports a graph it has not made yet


class SeerlError(Exception):
    """The server refused a request (``status`` 4xx) or could not be reached (``status`` None)."""

    def __init__(self, message: str, status: int | None = None, body: Any = None) -> None:
        super().__init__(f"{status}: {message}" if status else message)
        self.message, self.status, self.body = message, status, body


class SeerlUnavailable(SeerlError):
    """No answer after every retry: connection refused, timed out, or 503 throughout."""


def _as_actions(value: Any) -> np.ndarray:
    array = np.asarray(value)
    if np.issubdtype(array.dtype, np.integer):
        return array.astype(np.int64)
    return array.astype(np.float32)


def act_body(key: str, observation: Any, **opts: Unpack[ActOptions]) -> dict:
    """The /act request body; ``key`` is ``"observation"`` or ``"observations"``.

    An option left at its default is left out of the body, except ``deterministic``.
    """
    options = act_options(opts)
    body: dict[str, Any] = {
        key: np.asarray(observation),
        "deterministic": bool(options["deterministic"]),
    }
    if options["strategy"] is not None:
        body["strategy"] = options["strategy"]
    if options["params"]:
        body["params"] = dict(options["params"])
    if options["members"] is not None:
        body["members"] = [int(k) for k in options["members"]]
    if options["seed"] is not None:
        body["seed"] = int(options["seed"])
    if options["return_members"]:
        body["return_members"] = True
    return body


def model_query(
    strategy: str | None, members: Sequence[int] | None, params: dict[str, Any] | None
) -> dict[str, str]:
    """The query of ``GET /model.onnx`` (options left unset are left out)."""
    query: dict[str, str] = {}
    if strategy is not None:
        query["strategy"] = strategy
    if members is not None:
        query["members"] = ",".join(str(int(k)) for k in members)
    if params:
        query["params"] = json.dumps(params, sort_keys=True)
    return query


def parse_act(payload: Any, *, batched: bool) -> ActResult | ActBatchResult:
    """Turn a decoded /act answer into a result; a malformed answer is a :class:`SeerlError`."""
    if not isinstance(payload, dict):
        raise SeerlError(f"unexpected /act answer: {payload!r:.200}")
    if "error" in payload or "detail" in payload:
        status = payload.get("status")
        raise SeerlError(error_message(payload), int(status) if status else None, payload)
    try:
        members = [int(k) for k in payload["members"]]
        raw = payload.get("member_actions")
        member_actions = None if raw is None else _as_actions(raw)
        common: dict[str, Any] = {
            "strategy": str(payload["strategy"]),
            "members": members,
            "member_actions": member_actions,
            "bundle": str(payload.get("bundle", "")),
        }
        if batched:
            agreement = np.asarray(payload["agreement"], dtype=np.float64)
            return ActBatchResult(
                actions=_as_actions(payload["actions"]), agreement=agreement, **common
            )
        return ActResult(
            action=_as_actions(payload["action"]), agreement=float(payload["agreement"]), **common
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise SeerlError(f"malformed /act answer (missing or bad {exc}): {payload!r:.200}") from exc


def error_message(payload: Any) -> str:
    """The human part of an error body: FastAPI's ``detail`` (string or list) or ``error``."""
    if not isinstance(payload, dict):
        return str(payload)
    detail = payload.get("detail", payload.get("error", payload))
    if isinstance(detail, list):  # pydantic validation errors
        parts = []
        for item in detail:
            if isinstance(item, dict):
                loc = ".".join(str(p) for p in item.get("loc", []) if p != "body")
                parts.append(f"{loc}: {item.get('msg', item)}" if loc else str(item.get("msg")))
            else:
                parts.append(str(item))
        return "; ".join(parts)
    if isinstance(detail, dict):
        return str(detail.get("message", detail))
    return str(detail)


def _retry_after(response: httpx.Response | None, attempt: int, backoff: float) -> float:
    """Seconds to wait before the next try: the server's Retry-After, else exponential backoff."""
    if response is not None:
        header = response.headers.get("retry-after")
        try:
            if header is not None:
                return min(max(float(header), 0.0), MAX_BACKOFF_S)
        except ValueError:  # an HTTP date: fall back to our own backoff
            pass
    return min(backoff * 2**attempt, MAX_BACKOFF_S)


class _Base:
    def __init__(
        self,
        url: str,
        *,
        codec: str = "json",
        timeout: float = 10.0,
        retries: int = 3,
        backoff: float = 0.1,
        api_key: str | None = None,
    ) -> None:
        if not url.startswith(("http://", "https://")):
            raise ValueError(f"server URL must start with http:// or https://, got {url!r}")
        if retries < 0:
            raise ValueError(f"retries must be >= 0, got {retries}")
        self.url = url.rstrip("/")
        self.codec: Codec = check_codec(codec)
        self.timeout, self.retries, self.backoff = timeout, retries, backoff
        self.headers = {"accept": CODECS[self.codec]}
        if api_key:  # the server's optional key on /act, /act/ws and /info
            self.headers[API_KEY_HEADER] = api_key

    def _check(self, response: httpx.Response) -> Any:
        payload = _decoded(response)
        if response.status_code >= 400:
            raise SeerlError(error_message(payload), response.status_code, payload)
        return payload

    def _unavailable(self, path: str, last: Exception | httpx.Response | None) -> SeerlUnavailable:
        if isinstance(last, httpx.Response):
            why = f"503 {error_message(_decoded(last))}"
        else:
            why = f"{type(last).__name__}: {last}"
        return SeerlUnavailable(
            f"server {self.url} unavailable for {path} after {self.retries + 1} tries ({why})"
        )


def _decoded(response: httpx.Response) -> Any:
    try:
        return decode_response(response.content, response.headers.get("content-type"))
    except Exception:  # a proxy's HTML page, truncated body...
        return response.text


class SeerlClient(_Base):
    """Synchronous client. ``transport`` lets tests plug in an ``httpx`` transport.

    ``local=True``: ``act``/``act_batch`` run the server's ensemble in this process, from the
    graph of ``GET /model.onnx`` (one per strategy, members and params asked for, fetched on
    first use) in ONNX Runtime, and fetch the graphs again when ``GET /info`` names another
    bundle, checked every ``refresh_s`` seconds in a background thread (0: only when
    ``client.local.refresh()`` is called). Greedy answers only: ``deterministic=False`` is a
    ``ValueError`` (sampling needs the server). The WebSocket session still goes to the server.
    """

    def __init__(
        self,
        url: str,
        *,
        transport: httpx.BaseTransport | None = None,
        local: bool = False,
        refresh_s: float = 1.0,
        **kwargs: Any,
    ):
        super().__init__(url, **kwargs)
        self._kwargs = kwargs
        self._http = httpx.Client(
            base_url=self.url, timeout=self.timeout, headers=self.headers, transport=transport
        )
        self.local: LocalGraphs | None = None
        if local:
            from clients.graph import LocalGraphs

            self.local = LocalGraphs(self, refresh_s=refresh_s)

    def __enter__(self) -> SeerlClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self.local is not None:
            self.local.close()
        self._http.close()

    def twin(self) -> SeerlClient:
        """Another client of the same server with the same settings (its own connections), for
        another thread."""
        return SeerlClient(self.url, **self._kwargs)

    def _request(
        self,
        method: str,
        path: str,
        body: dict | None = None,
        *,
        query: dict[str, str] | None = None,
        timeout: float | None = None,
        raw: bool = False,
    ) -> Any:
        """The decoded answer (``raw``: the httpx response, its status checked)."""
        content = None if body is None else encode(body, self.codec)
        headers = {} if body is None else {"content-type": CODECS[self.codec]}
        wait = self.timeout if timeout is None else timeout
        last: Exception | httpx.Response | None = None
        for attempt in range(self.retries + 1):
            response = None
            try:
                response = self._http.request(
                    method, path, content=content, headers=headers, params=query, timeout=wait
                )
                if response.status_code != RETRY_STATUS:
                    if raw and response.status_code < 400:
                        return response
                    return self._check(response)
                last = response
            except (httpx.TransportError, httpx.TimeoutException) as exc:
                last = exc
            if attempt < self.retries:
                time.sleep(_retry_after(response, attempt, self.backoff))
        raise self._unavailable(path, last)

    def _probe(self, path: str) -> bool:
        try:
            return self._http.get(path).status_code == 200
        except httpx.HTTPError:
            return False

    def healthz(self) -> bool:
        """True when the process answers (one try, no retries)."""
        return self._probe("/healthz")

    def readyz(self) -> bool:
        """True when a bundle is loaded (one try, no retries)."""
        return self._probe("/readyz")

    def wait_ready(self, timeout: float = 30.0, interval: float = 0.1) -> None:
        """Poll /readyz until it answers 200; :class:`SeerlUnavailable` after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while not self.readyz():
            if time.monotonic() > deadline:
                raise SeerlUnavailable(f"server {self.url} not ready after {timeout:g} s")
            time.sleep(interval)

    def info(self) -> dict:
        """GET /info: bundle id, env spec, spaces, algorithm, loaded members, strategies."""
        return self._request("GET", "/info")

    def model_onnx(
        self,
        strategy: str | None = None,
        members: Sequence[int] | None = None,
        params: dict[str, Any] | None = None,
    ) -> tuple[bytes, str]:
        """GET /model.onnx: (the ensemble's answer as one ONNX graph, the id of the bundle it
        was made from); unset options take the bundle's default decision."""
        response = self._request(
            "GET",
            "/model.onnx",
            query=model_query(strategy, members, params),
            timeout=max(self.timeout, EXPORT_TIMEOUT_S),
            raw=True,
        )
        return response.content, response.headers.get("x-seerl-bundle", "")

    def act(self, observation: Any, **opts: Unpack[ActOptions]) -> ActResult:
        """POST /act for one observation; ``opts``: :class:`seerl.served.ActOptions`."""
        if self.local is not None:
            return self.local.act(observation, **opts)
        payload = self._request("POST", "/act", act_body("observation", observation, **opts))
        return parse_act(payload, batched=False)  # type: ignore[return-value]

    def act_batch(self, observations: Any, **opts: Unpack[ActOptions]) -> ActBatchResult:
        """POST /act for a batch (leading axis N); the same ``opts`` as :meth:`act`."""
        if self.local is not None:
            return self.local.act_batch(observations, **opts)
        payload = self._request("POST", "/act", act_body("observations", observations, **opts))
        return parse_act(payload, batched=True)  # type: ignore[return-value]

    @contextmanager
    def session(self) -> Iterator[ActSession]:
        """A WebSocket session on ``/act/ws`` for an episode loop (one connection, many acts)."""
        from clients.session import ActSession

        session = ActSession(self)
        try:
            yield session
        finally:
            session.close()


class AsyncSeerlClient(_Base):
    """The asynchronous twin of :class:`SeerlClient` (``await client.act(obs)``)."""

    def __init__(
        self, url: str, *, transport: httpx.AsyncBaseTransport | None = None, **kwargs: Any
    ):
        super().__init__(url, **kwargs)
        self._http = httpx.AsyncClient(
            base_url=self.url, timeout=self.timeout, headers=self.headers, transport=transport
        )

    async def __aenter__(self) -> AsyncSeerlClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await self._http.aclose()

    async def _request(self, method: str, path: str, body: dict | None = None) -> Any:
        content = None if body is None else encode(body, self.codec)
        headers = {} if body is None else {"content-type": CODECS[self.codec]}
        last: Exception | httpx.Response | None = None
        for attempt in range(self.retries + 1):
            response = None
            try:
                response = await self._http.request(method, path, content=content, headers=headers)
                if response.status_code != RETRY_STATUS:
                    return self._check(response)
                last = response
            except (httpx.TransportError, httpx.TimeoutException) as exc:
                last = exc
            if attempt < self.retries:
                await asyncio.sleep(_retry_after(response, attempt, self.backoff))
        raise self._unavailable(path, last)

    async def _probe(self, path: str) -> bool:
        try:
            return (await self._http.get(path)).status_code == 200
        except httpx.HTTPError:
            return False

    async def healthz(self) -> bool:
        return await self._probe("/healthz")

    async def readyz(self) -> bool:
        return await self._probe("/readyz")

    async def info(self) -> dict:
        return await self._request("GET", "/info")

    async def act(self, observation: Any, **opts: Unpack[ActOptions]) -> ActResult:
        payload = await self._request("POST", "/act", act_body("observation", observation, **opts))
        return parse_act(payload, batched=False)  # type: ignore[return-value]

    async def act_batch(self, observations: Any, **opts: Unpack[ActOptions]) -> ActBatchResult:
        body = act_body("observations", observations, **opts)
        payload = await self._request("POST", "/act", body)
        return parse_act(payload, batched=True)  # type: ignore[return-value]

    def session(self) -> AsyncActSession:
        """An async WebSocket session on ``/act/ws``: ``async with client.session() as ws``."""
        from clients.session import AsyncActSession

        return AsyncActSession(self)
