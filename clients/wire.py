"""What the HTTP clients and the WebSocket session share: the ``/act`` body a client sends, the
answer it parses, the errors it raises, and the base of the HTTP clients (URL, codec, retries).

The answers (``seerl.served``) and the options (``seerl.act_contract``) are the core's, so the in-process ensemble and the
server agree.
"""

from __future__ import annotations

import json
import os
import uuid
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import httpx
import numpy as np

from seerl.act_contract import ACT_OPTIONS, ActOption, ActOptions, act_options, wire_value
from seerl.served import ActBatchResult, ActResult
from seerl.wire import CODECS, Codec, check_codec, decode_response

if TYPE_CHECKING:
    from typing import Unpack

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


def act_body(
    key: str,
    observation: Any,
    *,
    contract: Sequence[ActOption] = ACT_OPTIONS,
    **opts: Unpack[ActOptions],
) -> dict:
    """The /act request body; ``key`` is ``"observation"`` or ``"observations"``.

    Every option of the contract (``seerl.act_contract``) as the body carries it; an option left
    at its default is left out, except those the contract always sends (``deterministic``).
    """
    options = act_options(opts, contract)
    body: dict[str, Any] = {key: np.asarray(observation)}
    for option in contract:
        value = wire_value(option, options[option.name])  # type: ignore[literal-required]
        if value is not None:
            body[option.name] = value
    return body


def new_episode_id() -> str:
    """A fresh episode id for strategy auto (the server takes 1-64 of A-Z a-z 0-9 . _ : -)."""
    return uuid.uuid4().hex


def report_body(return_: float, length: int) -> dict[str, Any]:
    """The body of ``POST /episodes/{id}``."""
    return {"return": float(return_), "length": int(length)}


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


def parse_answer(payload: Any, *, batched: bool) -> ActResult | ActBatchResult:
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
            "candidate": payload.get("candidate"),
            "episode": payload.get("episode"),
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
        feedback_token: str | None = None,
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
        # the bearer token of POST /episodes/{id} (strategy auto's reported returns)
        self.feedback_token = feedback_token or os.environ.get("SEERL_FEEDBACK_TOKEN") or None

    def _feedback_headers(self) -> dict[str, str]:
        if not self.feedback_token:
            raise SeerlError(
                "reporting a return needs the server's feedback token: "
                "SeerlClient(url, feedback_token=...) or SEERL_FEEDBACK_TOKEN"
            )
        return {"authorization": f"Bearer {self.feedback_token}"}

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
