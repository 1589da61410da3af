"""GET /healthz (process alive), /readyz (bundle loaded, not draining), /metrics (Prometheus)."""

from __future__ import annotations

from fastapi import APIRouter, Response
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from server.schemas import HealthResponse
from server.state import State

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=HealthResponse)
async def healthz() -> HealthResponse:
    """200 while the process runs."""
    return HealthResponse(status="ok")


@router.get(
    "/readyz",
    response_model=HealthResponse,
    responses={503: {"model": HealthResponse, "description": "no bundle loaded, or draining"}},
)
async def readyz(state: State) -> Response:
    """200 once a bundle is loaded; 503 before that and while shutting down."""
    loaded = state.runtime.current
    if loaded is None or state.runtime.draining:
        status = "draining" if state.runtime.draining else "loading"
        return JSONResponse({"status": status, "bundle": None}, status_code=503)
    return JSONResponse({"status": "ready", "bundle": loaded.id})


@router.get(
    "/metrics",
    response_class=Response,
    responses={200: {"content": {CONTENT_TYPE_LATEST: {}}, "description": "Prometheus text"}},
)
async def metrics(state: State) -> Response:
    """Request counts and latency per strategy, forward time, batch sizes, errors."""
    return Response(generate_latest(state.metrics.registry), media_type=CONTENT_TYPE_LATEST)
