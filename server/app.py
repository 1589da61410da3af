"""The FastAPI app: ``create_app(settings)``; the bundle is loaded in the lifespan, not at import."""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

import torch
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import Response
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import Message, Receive, Scope, Send

from seerl import __version__
from seerl.bundle import BundleError
from seerl.wire import CodecError, error_body
from server.batching import DirectForwarder, MicroBatcher
from server.errors import ApiError
from server.limits import InFlight, LimitsMiddleware
from server.metrics import ServerMetrics
from server.openapi import install_openapi
from server.routes import act, admin, episodes, health, info, model, page, stats
from server.runtime import Runtime, resolve_bundle_path
from server.schemas import error_message
from server.settings import ServerSettings
from server.state import ServerState, auto_summary

log = logging.getLogger("seerl.server")


def _error(status: int, detail: str, headers: dict[str, str] | None = None) -> Response:
    return Response(error_body(status, detail), status, headers, media_type="application/json")


def install_error_handlers(app: FastAPI) -> None:
    """Every error is JSON {detail, status}; unexpected ones are a 500 without internals."""

    @app.exception_handler(ApiError)
    async def api_error(_: Request, exc: ApiError) -> Response:
        return _error(exc.status, exc.detail, exc.headers)

    @app.exception_handler(CodecError)
    async def codec_error(_: Request, exc: CodecError) -> Response:
        return _error(exc.status, str(exc))

    @app.exception_handler(RequestValidationError)
    async def validation_error(_: Request, exc: RequestValidationError) -> Response:
        return _error(422, error_message(exc.errors()))

    @app.exception_handler(StarletteHTTPException)
    async def http_error(_: Request, exc: StarletteHTTPException) -> Response:
        return _error(exc.status_code, str(exc.detail), getattr(exc, "headers", None))

    @app.exception_handler(Exception)
    async def unexpected(request: Request, exc: Exception) -> Response:
        log.exception("unexpected error on %s %s", request.method, request.url.path)
        return _error(500, "internal server error")


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    """Load the bundle before serving; on shutdown, drain in-flight requests, then stop."""
    state: ServerState = app.state.seerl
    settings = state.settings
    torch.set_num_threads(settings.torch_threads)
    state.runtime.draining = False  # a lifespan may run again on the same app (test clients)
    state.startup_refusal = None
    path: Path | None = None
    try:
        path = resolve_bundle_path(settings.bundle)
        loaded = await state.runtime.load(path)
    except (BundleError, FileNotFoundError) as exc:
        # what uvicorn logs instead of a traceback (install_startup_refusal)
        state.startup_refusal = f"cannot serve {path or settings.bundle}: {exc}"
        raise
    state.metrics.set_bundle(loaded.id)
    await state.forwarder.start()
    try:
        yield
    finally:
        state.runtime.draining = True  # /readyz turns 503 so balancers stop sending
        if not await state.in_flight.wait_idle(settings.drain_timeout_s):
            log.warning("shutdown: requests still in flight after %.1f s", settings.drain_timeout_s)
        await state.forwarder.stop()


def install_startup_refusal(app: FastAPI) -> None:
    """A bundle refused at startup is one line in the log ("cannot serve BUNDLE: why"), not a
    traceback.

    Starlette reports a failed lifespan startup to the server with the traceback as the ASGI
    message, and uvicorn logs it before "Application startup failed. Exiting." (exit status 3).
    When the lifespan refused the bundle (``ServerState.startup_refusal``) the message is the
    refusal alone. Only the lifespan is wrapped: no request passes through this.
    """
    state: ServerState = app.state.seerl
    router_lifespan = app.router.lifespan

    async def lifespan(scope: Scope, receive: Receive, send: Send) -> None:
        async def report(message: Message) -> None:
            if message["type"] == "lifespan.startup.failed" and state.startup_refusal:
                message = {**message, "message": state.startup_refusal}
            await send(message)

        await router_lifespan(scope, receive, report)

    app.router.lifespan = lifespan  # type: ignore[method-assign]


def create_app(settings: ServerSettings | None = None) -> FastAPI:
    """Build the app from settings (the environment's ``SEERL_*`` when none are given)."""
    settings = settings or ServerSettings()
    metrics = ServerMetrics()
    in_flight = InFlight()
    metrics.in_flight.set_function(lambda: in_flight.act)
    forwarder = (
        MicroBatcher(
            metrics,
            window_s=settings.batch_window_ms / 1000.0,
            max_observations=settings.batch_max_observations,
            pending=lambda: in_flight.before_forward,
            inline_max_elements=settings.inline_forward_max_elements,
        )
        if settings.batching
        else DirectForwarder(metrics, inline_max_elements=settings.inline_forward_max_elements)
    )
    app = FastAPI(
        title="SEERL server",
        version=__version__,
        description="Serves a SEERL bundle: the selected snapshots of one training run, "
        "combined per request by an ensemble strategy (docs/architecture.md).",
        lifespan=lifespan,
    )
    app.state.seerl = ServerState(
        settings=settings,
        runtime=Runtime(
            settings.members, settings.strategy, settings.backend, settings.torch_threads
        ),
        metrics=metrics,
        in_flight=in_flight,
        forwarder=forwarder,
    )
    state: ServerState = app.state.seerl

    def read_auto() -> dict | None:
        loaded = state.runtime.current
        return None if loaded is None else auto_summary(state, loaded)

    metrics.track_auto(read_auto)
    app.include_router(act.router)
    app.include_router(info.router)
    app.include_router(episodes.router)  # POST /episodes/{id}: reported returns (strategy auto)
    app.include_router(model.router)  # GET /model.onnx: the ensemble as one ONNX graph
    app.include_router(health.router)
    app.include_router(stats.router)
    app.include_router(page.router)  # GET /: the page of the served ensemble
    if settings.token_bytes():
        app.include_router(admin.router)
    install_error_handlers(app)
    install_startup_refusal(app)
    install_openapi(app)  # /openapi.json describes the loaded bundle
    app.add_middleware(act.ActFastPath, state=app.state.seerl)  # inside the limits (added first)
    app.add_middleware(
        LimitsMiddleware,
        max_body_bytes=settings.max_body_bytes,
        max_concurrency=settings.max_concurrency,
        retry_after_s=settings.retry_after_s,
        linger_s=settings.linger_s,
        linger_max_bytes=settings.linger_max_bytes,
        in_flight=in_flight,
        metrics=metrics,
    )
    return app
