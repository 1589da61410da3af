"""POST /admin/reload: swap to another verified bundle (docs/architecture.md). Mounted only with a token."""

from __future__ import annotations

import logging
from pathlib import Path

from fastapi import APIRouter, Request
from pydantic import ValidationError

from seerl.bundle import MANIFEST, BundleError
from seerl.wire import decode_object, media_type
from server.errors import ApiError
from server.schemas import ErrorResponse, ReloadRequest, ReloadResponse, error_message
from server.state import State, check_bearer

log = logging.getLogger("seerl.server")
router = APIRouter(prefix="/admin", tags=["admin"])

_BODY = ReloadRequest.model_json_schema(ref_template="#/components/schemas/{model}")


def _holds_a_manifest(path: str) -> bool:
    try:
        return (Path(path) / MANIFEST).is_file()
    except (OSError, ValueError):  # a name too long, a NUL byte: no bundle there either
        return False


@router.post(
    "/reload",
    response_model=ReloadResponse,
    responses={
        code: {"model": ErrorResponse, "description": text}
        for code, text in {
            400: "malformed body",
            401: "no bearer token",
            403: "wrong token",
            404: "no bundle at that path (no manifest.json); the old one still serves",
            422: "the bundle failed verification; the old one still serves",
        }.items()
    },
    openapi_extra={
        "requestBody": {"required": True, "content": {"application/json": {"schema": _BODY}}}
    },
)
async def reload(request: Request, state: State) -> ReloadResponse:
    """Load another bundle atomically: the old one serves until the new one is verified."""
    expected = state.settings.token_bytes()
    assert expected is not None  # the router is only mounted with a token
    check_bearer(
        request.headers.get("authorization"),
        expected,
        needs="admin routes need 'Authorization: Bearer <token>'",
        wrong="wrong admin token",
    )
    codec = media_type(request.headers.get("content-type"))
    try:
        body = ReloadRequest.model_validate(decode_object(await request.body(), codec))
    except ValidationError as exc:
        msg = error_message(exc.errors())
        raise ApiError(422, f"expected {{'bundle': '<path on the server>'}}: {msg}") from None
    previous = state.runtime.current
    previous_id = previous.id if previous is not None else ""
    if not _holds_a_manifest(body.bundle):
        state.metrics.reloads.labels(outcome="refused").inc()
        raise ApiError(
            404,
            f"no bundle at {body.bundle[:300]!r}: {MANIFEST}: missing (a bundle is a directory "
            f"holding one); still serving {previous_id or 'nothing'}",
        )
    try:
        loaded = await state.runtime.load(body.bundle)
    except (BundleError, OSError, ValueError) as exc:
        state.metrics.reloads.labels(outcome="refused").inc()
        # %r: the path comes from the request, and newlines in it must not forge log lines
        log.warning("reload of %r refused: %r", body.bundle, str(exc))
        raise ApiError(
            422, f"bundle refused, still serving {previous_id or 'nothing'}: {exc}"
        ) from None
    state.metrics.reloads.labels(outcome="ok").inc()
    state.metrics.set_bundle(loaded.id)
    return ReloadResponse(
        bundle=loaded.id, previous=previous_id, members=list(loaded.member_indices)
    )
