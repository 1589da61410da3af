"""One /act request, top to bottom and transport-free: parse -> forward -> combine -> answer.

:func:`run_act` reads as TorchServe's ``handle()`` does: :func:`parse_act` validates a decoded
body against the loaded bundle and resolves its strategy, members and params once
(``ServedEnsemble.resolve``: one ``seerl.resolved.ResolvedRequest``, the one lookup of the
strategy's name) into an :class:`ActQuery`; the forward of those members runs on the server's
forwarder (inline or micro-batched, ``server.batching``); :func:`answer` combines them with that
same resolved request into the response payload.
The transports (``server.routes.act``: the HTTP fast path, the WebSocket) only hand it decoded
bodies. Every failure the client can cause is a ``server.errors.ApiError`` with a 4xx status and
a message that says what was expected.
"""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass
from itertools import chain
from typing import Any

import numpy as np
from pydantic import ValidationError

from seerl.combine import MemberOutputs
from seerl.resolved import ResolvedRequest
from seerl.served import ServedEnsemble
from seerl.spaces import BoxSpace, check_observations
from seerl.strategies import ParamsError
from server.auto import AUTO, AutoCandidate, check_episode_id
from server.errors import ApiError
from server.metrics import strategy_label
from server.schemas import ActRequest, error_message
from server.state import ServerState, auto_state, current_bundle

_OBS_TYPES = (list, tuple, int, float, bool, np.ndarray, np.generic)
_NESTING = frozenset({list, tuple})


@dataclass(frozen=True)
class ActQuery:
    """A validated /act request, bound to the bundle it was validated against."""

    observations: np.ndarray  # (N, *obs_shape), dtype of the space
    batched: bool
    resolved: ResolvedRequest  # the strategy's record, its checked params, the members' rows
    deterministic: bool
    seed: int | None
    return_members: bool


def validation_message(exc: ValidationError) -> str:
    """Pydantic errors of an /act body as one readable line (``server.schemas.error_message``)."""
    return error_message(exc.errors(include_url=False), accepted=ActRequest.model_fields)


def _holds_bool(value: Any) -> bool:
    """Whether nested lists hold a true/false (numpy would read it silently as 1/0).

    One axis at a time, with C-level iteration (map, chain): a Python loop over the rows of a
    batch would cost more than the rest of the request's validation.
    """
    level = value
    while True:
        if type(level) is bool:
            return True
        if not isinstance(level, (list, tuple)):
            return False
        types = set(map(type, level))
        if bool in types:
            return True
        if not types or not types <= _NESTING:  # empty, numbers reached, or a ragged mix
            return False
        level = list(chain.from_iterable(level))


def _observations(
    value: Any, loaded: ServedEnsemble, *, batched: bool, max_batch: int, max_abs: float
) -> np.ndarray:
    space = loaded.observation_space
    key = "observations" if batched else "observation"
    shape = tuple(space.shape) if isinstance(space, BoxSpace) else ()
    want = f"(N, {', '.join(map(str, shape))})" if batched else str(shape)
    dtype = space.dtype if isinstance(space, BoxSpace) else "int64"
    if not isinstance(value, _OBS_TYPES):
        raise ApiError(
            422,
            f"{key} must be an array of shape {want} and dtype {dtype} (nested lists, or an "
            f"__ndarray__ map in msgpack); got {type(value).__name__}",
        )
    if _holds_bool(value):  # an explicit msgpack array of dtype bool is still accepted
        raise ApiError(
            422, f"{key} must hold numbers of dtype {dtype} (shape {want}); got true/false"
        )
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError, OverflowError) as exc:
        raise ApiError(
            422, f"{key} must be a rectangular array of shape {want}: {str(exc)[:200]}"
        ) from None
    if batched:
        if arr.ndim == 0:
            raise ApiError(422, f"observations must be a batch of shape {want}; got a scalar")
        if arr.shape[0] == 0:
            raise ApiError(422, f"empty batch: observations needs at least one observation {want}")
        if arr.shape[0] > max_batch:
            raise ApiError(
                422,
                f"batch of {arr.shape[0]} observations exceeds this server's limit of {max_batch}; "
                "split it into several requests",
            )
    try:
        checked = check_observations(arr, space, batched=batched)
    except (ValueError, TypeError) as exc:
        message = str(exc)
        prefix = "" if message.startswith("observation") else f"{key}: "
        raise ApiError(422, f"{prefix}{message} (expected dtype {dtype})") from None
    # On the values as sent (before the float32 cast rounds them), as the OpenAPI bounds say.
    if arr.dtype.kind in "iuf" and not (np.abs(arr) <= max_abs).all():
        raise ApiError(
            422, f"{key} values must lie in [-{max_abs:g}, {max_abs:g}] (this server's limit)"
        )
    return checked


def _resolve(
    strategy: str | None,
    members: list[int] | None,
    params: dict[str, Any] | None,
    loaded: ServedEnsemble,
) -> ResolvedRequest:
    """The request's strategy, members and params, resolved once by the served ensemble's rule
    (the default answer when it names neither strategy nor members); ApiError(422) naming the
    valid ones otherwise, a refused param's message after the strategy it was given to."""
    try:
        return loaded.resolve(strategy, members, params)
    except ParamsError as exc:  # the strategy's record refused a param (one rule, one message)
        raise ApiError(422, f"strategy {exc.strategy!r}: {exc}") from None
    except ValueError as exc:  # unknown strategy or member, empty or repeated members
        raise ApiError(422, str(exc)) from None


def parse_act(
    payload: dict[str, Any],
    loaded: ServedEnsemble,
    *,
    max_batch: int,
    max_observation_abs: float = math.inf,
) -> ActQuery:
    """A decoded body -> ActQuery; ApiError(422) naming what was expected otherwise.

    ``max_batch`` and ``max_observation_abs`` are the server's limits (its settings).
    """
    try:
        request: dict[str, Any] = vars(ActRequest.model_validate(payload))  # field -> value
    except ValidationError as exc:
        raise ApiError(422, validation_message(exc)) from None
    has_one, has_batch = request["observation"] is not None, request["observations"] is not None
    if has_one == has_batch:
        raise ApiError(
            422,
            "send exactly one of 'observation' (one observation) or 'observations' (a batch "
            f"with a leading axis N); got {'both' if has_one else 'neither'}",
        )
    obs = _observations(
        request["observations"] if has_batch else request["observation"],
        loaded,
        batched=has_batch,
        max_batch=max_batch,
        max_abs=max_observation_abs,
    )
    return ActQuery(
        observations=obs,
        batched=has_batch,
        resolved=_resolve(request["strategy"], request["members"], request["params"], loaded),
        deterministic=request["deterministic"],
        seed=request["seed"],
        return_members=request["return_members"],
    )


def answer(loaded: ServedEnsemble, query: ActQuery, out: MemberOutputs) -> dict[str, Any]:
    """Aggregate the members' outputs for ``query`` into the /act response payload."""
    resolved = query.resolved
    try:
        combined = loaded.combine(out, resolved, deterministic=query.deterministic, seed=query.seed)
    except ValueError as exc:  # what the core refuses after parsing (non-finite member actions)
        raise ApiError(422, f"strategy {resolved.name!r}: {exc}") from None
    actions, agreement, member_actions = combined
    payload: dict[str, Any] = {}
    if query.batched:
        payload["actions"] = actions
        payload["agreement"] = agreement
    else:
        payload["action"] = int(actions[0]) if loaded.kind == "discrete" else actions[0]
        payload["agreement"] = float(agreement[0])
    payload["strategy"] = resolved.name
    payload["members"] = resolved.members
    if query.return_members:
        payload["member_actions"] = member_actions if query.batched else member_actions[:, 0]
    payload["bundle"] = loaded.id
    return payload


def asks_for_auto(payload: dict[str, Any], default_answer: str) -> bool:
    """Whether the body asks for ``auto``: by name, or (under ``--default auto``) by naming
    neither strategy nor members while carrying an episode."""
    strategy = payload.get("strategy")
    if strategy == AUTO:
        return True
    return (
        default_answer == AUTO
        and strategy is None
        and payload.get("members") is None
        and payload.get("episode") is not None
    )


async def _auto_payload(
    state: ServerState, loaded: ServedEnsemble, payload: dict[str, Any], client: str
) -> tuple[dict[str, Any], AutoCandidate | None, str | None]:
    """The body with its episode resolved: under ``auto`` the assigned candidate's strategy and
    members replace ``auto``; otherwise the episode is dropped (served as asked, never counted)."""
    body = dict(payload)
    episode = body.pop("episode", None)
    if not asks_for_auto(payload, state.settings.default_answer):
        if episode is not None:
            check_episode_id(episode)
            auto = state.autos.get(loaded.id)
            if auto is not None and episode in auto.episodes:
                raise ApiError(
                    409,
                    f"episode {episode!r} is served by 'auto' (candidate "
                    f"{auto.episodes[episode]!r}); a request in it cannot name a strategy or "
                    "members: send strategy 'auto' (or none, under --default auto)",
                )
        return body, None, None
    if body.get("members") is not None:
        raise ApiError(422, "strategy 'auto' chooses the members itself; leave out 'members'")
    if body.get("params"):
        raise ApiError(422, "strategy 'auto' takes no params; leave out 'params'")
    if episode is None:
        raise ApiError(
            422,
            "strategy 'auto' serves one candidate per episode: give the episode's id in "
            "'episode' (1-64 characters from A-Z a-z 0-9 . _ : -, the same in every request of "
            "the episode), then report its return to POST /episodes/{id}",
        )
    episode = check_episode_id(episode)
    auto = auto_state(state, loaded)
    candidate = auto.by_name.get(auto.episodes.get(episode, ""))
    if candidate is None:  # a new episode: its assignment is written to the log first
        candidate = await asyncio.to_thread(auto.assign, episode, client)
    body["strategy"], body["members"] = candidate.strategy, list(candidate.members)
    return body, candidate, episode


def _refused_label(payload: Any, default: str | None) -> str:
    """The metrics label of a request refused before its strategy was resolved: the name it
    sent when registered (``strategy_label``), the default strategy when it sent none."""
    if not isinstance(payload, dict):
        return "invalid"
    strategy = payload.get("strategy")
    if strategy is None and default is not None:
        return default
    return strategy_label(strategy)


async def run_act(
    state: ServerState, payload: dict[str, Any], transport: str, client: str = ""
) -> dict[str, Any]:
    """One decoded request -> the response payload; ApiError for anything the client got wrong.

    ``client`` (its address) is recorded with the episodes it opens under ``auto``.
    """
    start = time.perf_counter()
    label: str | None = None  # the metrics label: the resolved strategy's name, or auto
    default: str | None = None  # the bundle's default strategy, once it is known
    status = "200"
    candidate: AutoCandidate | None = None
    episode: str | None = None
    try:
        loaded = current_bundle(state)
        default = loaded.default_strategy
        if "episode" in payload or payload.get("strategy") == AUTO:
            payload, candidate, episode = await _auto_payload(state, loaded, payload, client)
        state.in_flight.before_forward += 1  # the micro-batcher waits for these
        try:
            query = parse_act(
                payload,
                loaded,
                max_batch=state.settings.max_batch,
                max_observation_abs=state.settings.max_observation_abs,
            )
            label = AUTO if candidate is not None else query.resolved.name
            out = await state.forwarder.forward(loaded, query.observations, query.resolved.rows)
        finally:
            state.in_flight.before_forward -= 1
        result = answer(loaded, query, out)
        if candidate is not None:
            result["candidate"], result["episode"] = candidate.name, episode
        elif (
            state.settings.default_answer == AUTO
            and payload.get("strategy") is None
            and payload.get("members") is None
        ):  # the default answer: the decision's winner
            result["candidate"] = auto_state(state, loaded).winner.name
        return result
    except ApiError as exc:
        status = str(exc.status)
        raise
    except Exception:
        status = "500"
        raise
    finally:
        if label is None:  # refused before its strategy was resolved
            label = AUTO if candidate is not None else _refused_label(payload, default)
        state.metrics.request_done(
            transport,
            label,
            status,
            time.perf_counter() - start,
            route="/act/ws" if transport == "ws" else "/act",
        )
