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
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

import httpx

from clients.wire import (
    EXPORT_TIMEOUT_S,
    RETRY_STATUS,
    ActBatchResult,
    ActOptions,
    ActResult,
    SeerlError,
    SeerlUnavailable,
    _Base,
    _retry_after,
    act_body,
    error_message,
    model_query,
    new_episode_id,
    parse_answer,
    report_body,
)
from seerl.wire import CODECS, encode

# the client's whole surface in one import (the shared pieces live in clients.wire)
__all__ = [
    "ActBatchResult",
    "ActOptions",
    "ActResult",
    "AsyncSeerlClient",
    "SeerlClient",
    "SeerlError",
    "SeerlUnavailable",
    "act_body",
    "error_message",
    "new_episode_id",
    "parse_answer",
]


def _outside_the_loop(episode: str | None) -> None:
    if episode is not None:
        raise ValueError(
            "episode= is strategy auto's, which the server runs: a client with local=True acts "
            "in this process, outside that loop (docs/auto.md)"
        )


if TYPE_CHECKING:
    from typing import Unpack

    from clients.graph import LocalGraphs
    from clients.session import ActSession, AsyncActSession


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

    def act(
        self, observation: Any, *, episode: str | None = None, **opts: Unpack[ActOptions]
    ) -> ActResult:
        """POST /act for one observation; ``opts``: :class:`seerl.served.ActOptions`.

        ``episode``: the id of the episode this step belongs to (strategy ``auto``, docs/auto.md:
        the answer's ``candidate`` serves the whole episode; report it with :meth:`report`).
        """
        if self.local is not None:
            _outside_the_loop(episode)
            return self.local.act(observation, **opts)
        body = act_body("observation", observation, **opts)
        if episode is not None:
            body["episode"] = episode
        payload = self._request("POST", "/act", body)
        return parse_answer(payload, batched=False)  # type: ignore[return-value]

    def act_batch(
        self, observations: Any, *, episode: str | None = None, **opts: Unpack[ActOptions]
    ) -> ActBatchResult:
        """POST /act for a batch (leading axis N); the same ``opts`` as :meth:`act`."""
        if self.local is not None:
            _outside_the_loop(episode)
            return self.local.act_batch(observations, **opts)
        body = act_body("observations", observations, **opts)
        if episode is not None:
            body["episode"] = episode
        payload = self._request("POST", "/act", body)
        return parse_answer(payload, batched=True)  # type: ignore[return-value]

    def report(self, episode: str, return_: float, length: int) -> dict:
        """POST /episodes/{episode}: the return and length of an episode served by ``auto``,
        with the feedback token; the server's acknowledgement (it names the candidate)."""
        response = self._http.post(
            f"/episodes/{episode}",
            content=encode(report_body(return_, length), "json"),
            headers={"content-type": CODECS["json"], **self._feedback_headers()},
        )
        return self._check(response)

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
        return parse_answer(payload, batched=False)  # type: ignore[return-value]

    async def act_batch(self, observations: Any, **opts: Unpack[ActOptions]) -> ActBatchResult:
        body = act_body("observations", observations, **opts)
        payload = await self._request("POST", "/act", body)
        return parse_answer(payload, batched=True)  # type: ignore[return-value]

    def session(self) -> AsyncActSession:
        """An async WebSocket session on ``/act/ws``: ``async with client.session() as ws``."""
        from clients.session import AsyncActSession

        return AsyncActSession(self)
