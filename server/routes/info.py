"""GET /info: the manifest summary of the bundle being served (docs/architecture.md)."""

from __future__ import annotations

from fastapi import APIRouter

from server.schemas import ErrorResponse, InfoResponse
from server.state import ApiKey, State, auto_summary, current_bundle

router = APIRouter(tags=["info"])


@router.get(
    "/info",
    response_model=InfoResponse,
    responses={503: {"model": ErrorResponse, "description": "no bundle loaded yet"}},
)
async def info(state: State, _: ApiKey) -> InfoResponse:
    """Bundle id, env, spaces, algorithm, loaded members and the strategies valid here."""
    loaded = current_bundle(state)
    summary = loaded.info()
    summary.pop("all_members")  # /info lists the loaded members (``seerl serve --members``)
    return InfoResponse(
        **summary,
        default_answer=state.settings.default_answer,
        auto=auto_summary(state, loaded),
        limits={
            "max_batch": state.settings.max_batch,
            "max_body_bytes": state.settings.max_body_bytes,
            "max_concurrency": state.settings.max_concurrency,
        },
    )
