"""POST /episodes/{id}: a client reports the return of an episode ``auto`` served
(:mod:`server.episodes`)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Request
from pydantic import BaseModel, ConfigDict, Field

from seerl.wire import decode_object, media_type
from server.auto import EPISODE_PATTERN, check_episode_id
from server.episodes import report_episode
from server.schemas import ErrorResponse
from server.state import State, current_bundle

router = APIRouter(tags=["episodes"])


class EpisodeReport(BaseModel):
    """The end of an episode, as the client saw it."""

    model_config = ConfigDict(extra="forbid")

    return_: float = Field(alias="return", description="the episode's undiscounted return")
    length: int = Field(ge=1, description="its number of agent steps")


class EpisodeAck(BaseModel):
    """A report recorded (committed to the episode log before this answer)."""

    episode: str
    candidate: str = Field(description="the candidate that served the episode")
    return_: float = Field(alias="return")
    length: int
    bundle: str
    recorded: bool


@router.post(
    "/episodes/{episode}",
    response_model=EpisodeAck,
    response_model_by_alias=True,
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {"application/json": {"schema": EpisodeReport.model_json_schema()}},
        }
    },
    responses={
        code: {"model": ErrorResponse, "description": text}
        for code, text in {
            400: "malformed JSON/msgpack body",
            401: "no bearer token",
            403: "wrong feedback token, or reports are off (no --feedback-token)",
            404: "no open auto episode of that id (never opened, or expired)",
            409: "the episode has reported already",
            422: "a return that is not a finite number within the bound, a bad length",
            415: "unsupported Content-Type",
            429: "too many reports from this client",
        }.items()
    },
)
async def report(
    episode: Annotated[
        str, Path(pattern=EPISODE_PATTERN, description="the `episode` of the /act bodies")
    ],
    request: Request,
    state: State,
) -> EpisodeAck:
    """Report an ``auto`` episode's return once, with ``Authorization: Bearer <feedback token>``.

    The id is the ``episode`` the client sent in its ``/act`` bodies (pattern
    ``^[A-Za-z0-9._:-]{1,64}$``); the answer names the candidate that served it.
    """
    check_episode_id(episode)
    loaded = current_bundle(state)
    raw = await request.body()
    body = (
        decode_object(raw, media_type(request.headers.get("content-type"))) if raw.strip() else None
    )
    ack = await report_episode(
        state,
        loaded,
        episode,
        body,
        authorization=request.headers.get("authorization"),
        client=request.client.host if request.client else "",
    )
    return EpisodeAck.model_validate(ack)
