"""What the app holds between requests, and the ``Annotated`` dependency aliases of the routes."""

from __future__ import annotations

import hmac
from dataclasses import dataclass, field
from typing import Annotated

from fastapi import Depends, Request

from seerl.served import ServedEnsemble
from server.auto import AUTO, AutoState, RateLimit
from server.batching import Forwarder
from server.episode_log import EpisodeLog, default_state_dir
from server.errors import ApiError
from server.graphs import GraphCache
from server.limits import InFlight
from server.metrics import ServerMetrics
from server.runtime import Runtime
from server.settings import ServerSettings
from server.stats import StatsWindow

API_KEY_HEADER = "x-api-key"


@dataclass
class ServerState:
    """Settings, the loaded bundle (via the runtime), metrics and the forward runner of one app."""

    settings: ServerSettings
    runtime: Runtime
    metrics: ServerMetrics
    in_flight: InFlight
    forwarder: Forwarder
    stats: StatsWindow = field(default_factory=StatsWindow)  # GET /stats's sliding window
    startup_refusal: str | None = None  # why the lifespan refused the bundle, for the log
    graphs: GraphCache = field(default_factory=GraphCache)  # GET /model.onnx's exported graphs
    # strategy "auto": the episode log (opened on first use) and each bundle's bandit
    episode_log: EpisodeLog | None = None
    autos: dict[str, AutoState] = field(default_factory=dict)
    report_limit: RateLimit | None = None


# Dependencies are ``async def``: FastAPI runs plain ``def`` ones in a thread pool (~0.3 ms each).
async def server_state(request: Request) -> ServerState:
    return request.app.state.seerl


State = Annotated[ServerState, Depends(server_state)]


def current_bundle(state: ServerState) -> ServedEnsemble:
    """The bundle serving now; 503 (with Retry-After) before one is loaded or while draining."""
    loaded = state.runtime.current
    if loaded is None or state.runtime.draining:
        reason = "shutting down" if state.runtime.draining else "no bundle loaded yet"
        raise ApiError(503, f"not ready: {reason}; retry later", {"Retry-After": "1"})
    return loaded


def auto_state(state: ServerState, loaded: ServedEnsemble) -> AutoState:
    """The bandit of ``loaded`` (built on first use); ApiError(422) when auto is off here."""
    auto = state.autos.get(loaded.id)
    if auto is not None:
        return auto
    settings = state.settings
    if settings.feedback_token_bytes() is None:
        raise ApiError(
            422,
            f"strategy {AUTO!r} is off on this server: it learns from reported returns, which "
            "need `seerl serve --feedback-token TOKEN`",
        )
    if state.episode_log is None:
        state.episode_log = EpisodeLog(settings.auto_state or default_state_dir())
    auto = AutoState(
        loaded,
        state.episode_log,
        alpha=settings.auto_alpha,
        rank_by=settings.auto_rank_by,
        floor=None if settings.auto_floor == "none" else settings.auto_floor,
        ttl_s=settings.auto_episode_ttl_s,
        return_bound=settings.auto_return_bound,
    )
    if len(state.autos) >= 8:  # reloads: keep the newest bundles' bandits
        state.autos.pop(next(iter(state.autos)))
    state.autos[loaded.id] = auto
    return auto


def auto_summary(state: ServerState, loaded: ServedEnsemble) -> dict | None:
    """``auto``'s table for ``loaded`` (/info, /stats, the page); None where auto is off or the
    bundle has no decision table."""
    if state.settings.feedback_token_bytes() is None:
        return None
    try:
        return auto_state(state, loaded).state()
    except ApiError:
        return None


def secret_matches(given: str | None, expected: bytes) -> bool:
    """Constant-time comparison (hmac.compare_digest) of a presented secret."""
    return given is not None and hmac.compare_digest(given.encode(), expected)


def check_bearer(authorization: str | None, expected: bytes, *, needs: str, wrong: str) -> None:
    """ApiError 401 (``needs``: what the header must say) unless ``authorization`` is
    ``Bearer <expected>``, 403 (``wrong``) for another secret; compared in constant time."""
    scheme, _, given = (authorization or "").partition(" ")
    if scheme.lower() != "bearer" or not given:
        raise ApiError(401, needs, {"WWW-Authenticate": "Bearer"})
    if not secret_matches(given.strip(), expected):
        raise ApiError(403, wrong)


def check_api_key(state: ServerState, given: str | None) -> None:
    expected = state.settings.api_key_bytes()
    if expected is not None and not secret_matches(given, expected):
        raise ApiError(401, "missing or wrong API key: send it in the X-API-Key header")


async def require_api_key(request: Request) -> None:
    check_api_key(request.app.state.seerl, request.headers.get(API_KEY_HEADER))


ApiKey = Annotated[None, Depends(require_api_key)]
