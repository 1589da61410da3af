"""``GET /openapi.json`` generated from the loaded bundle, so clients and fuzzers see the real contract.

``POST /act`` is answered ahead of FastAPI's router (``server.routes.act.ActFastPath``), so this
module writes its operation (:func:`act_operation`); the generic body is the contract's pydantic
model (``observation: Any``). With a bundle loaded the request body is built from it: the
observation space's shape as nested arrays (``minItems == maxItems`` per axis) with its number
type and bounds, the strategies of its action kind as an enum, each strategy's params, the loaded
member indices, each option of the contract by its kind (``seerl.act_contract``), and "exactly
one of observation / observations" as a ``oneOf`` of required sets. Every constraint is
one the server enforces (:func:`server.act.parse_act`), no more and no less, so a schema-valid
body is accepted and a schema-invalid one refused. The document is rebuilt when the bundle changes
(``POST /admin/reload``); the pydantic model's generic schema stands in before a bundle is loaded.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from fastapi import FastAPI

from seerl.act_contract import ACT_OPTIONS, MAX_SEED, ActOption
from seerl.graph.strategies import GRAPH_KERNELS
from seerl.served import ServedEnsemble
from seerl.spaces import BoxSpace, Space
from seerl.strategies import STRATEGIES
from seerl.wire import JSON, MSGPACK
from server.auto import AUTO, EPISODE_PATTERN
from server.schemas import ActRequest, ActResponse, ErrorResponse
from server.settings import ServerSettings
from server.state import ServerState

Schema = dict[str, Any]

_NULL: Schema = {"type": "null"}


def _nullable(schema: Schema) -> Schema:
    return {"anyOf": [schema, _NULL]}


def _element_schema(dtype: str, low: float, high: float, max_abs: float) -> Schema:
    """One number of an observation: its JSON type and the bounds the server checks."""
    if np.issubdtype(np.dtype(dtype), np.integer):
        info = np.iinfo(np.dtype(dtype))  # integer boxes (images): values checked in [low, high]
        lowest = max(low, float(info.min), -max_abs)
        highest = min(high, float(info.max), max_abs)
        return {"type": "integer", "minimum": math.ceil(lowest), "maximum": math.floor(highest)}
    # Float boxes: any value within the server's limit is served (observations a little outside
    # an env's declared box are common, e.g. LunarLander's), so the box is documented, not enforced.
    schema: Schema = {"type": "number", "minimum": -max_abs, "maximum": max_abs}
    if np.isfinite(low) or np.isfinite(high):
        schema["description"] = f"declared box [{low:g}, {high:g}] (not enforced)"
    return schema


def _array_schema(dtype: str, low: np.ndarray, high: np.ndarray, max_abs: float) -> Schema:
    """Nested arrays of ``low.shape``; equal bounds along an axis share one ``items`` schema."""
    if low.ndim == 0:
        return _element_schema(dtype, float(low), float(high), max_abs)
    n = int(low.shape[0])
    array: Schema = {"type": "array", "minItems": n, "maxItems": n}
    if (low == low[:1]).all() and (high == high[:1]).all():
        array["items"] = _array_schema(dtype, low[0], high[0], max_abs)
    else:
        array["prefixItems"] = [_array_schema(dtype, low[i], high[i], max_abs) for i in range(n)]
        array["items"] = False
    return array


def observation_schema(space: Space, *, max_abs: float) -> Schema:
    """JSON Schema of one observation of ``space`` (nested lists; a discrete one is an integer).

    ``max_abs`` is the server's limit on an observation value's magnitude.
    """
    if not isinstance(space, BoxSpace):
        return {"type": "integer", "minimum": 0, "maximum": space.n - 1}
    schema = _array_schema(space.dtype, np.asarray(space.low), np.asarray(space.high), max_abs)
    shape = ", ".join(map(str, space.shape))
    schema["description"] = f"shape ({shape}), dtype {space.dtype}" + (
        f"; {schema['description']}" if "description" in schema else ""
    )
    return schema


def params_schema(strategy: str) -> Schema:
    """The ``params`` a strategy accepts: its parameters (with defaults), ``{}`` or null."""
    params = STRATEGIES[strategy].params
    if not params:
        return _nullable({"type": "object", "maxProperties": 0, "description": "no params"})
    properties = {name: {**p.schema, "default": p.default} for name, p in params.items()}
    return _nullable({"type": "object", "properties": properties, "additionalProperties": False})


def _ref(name: str) -> Schema:
    return {"$ref": f"#/components/schemas/{name}"}


def _option_schemas(
    loaded: ServedEnsemble, settings: ServerSettings
) -> dict[str, Callable[[ActOption], Schema]]:
    """Per kind of act option (``seerl.act_contract``), its schema for ``loaded``."""
    members = list(loaded.member_indices)
    strategies = list(loaded.strategies)
    if settings.feedback_token_bytes() is not None:
        strategies.append(AUTO)
    return {
        "strategy": lambda option: _nullable(
            {
                "type": "string",
                "enum": strategies,
                "description": f"valid for this {loaded.kind} action space; null or absent: "
                f"the default answer ({loaded.default_strategy!r})",
            }
        ),
        "params": lambda option: {
            "anyOf": [{"type": "object"}, _NULL],
            "description": "parameters of the strategy in force: "
            + "; ".join(f"{name}: {STRATEGIES[name].defaults or '{}'}" for name in strategies),
        },
        "members": lambda option: _nullable(
            {
                "type": "array",
                "items": {"type": "integer", "enum": members},
                "minItems": 1,
                "maxItems": len(members),
                "uniqueItems": True,
                "description": option.description,
            }
        ),
        "flag": lambda option: {
            "type": "boolean",
            "default": option.default,
            "description": option.description,
        },
        "seed": lambda option: _nullable(
            {
                "type": "integer",
                "minimum": 0,
                "maximum": MAX_SEED,
                "description": option.description,
            }
        ),
    }


def act_schemas(
    loaded: ServedEnsemble,
    settings: ServerSettings,
    options: Sequence[ActOption] = ACT_OPTIONS,
) -> dict[str, Schema]:
    """The body of ``POST /act`` for ``loaded`` within the server's limits (``settings``).

    Named schemas for ``components.schemas``: ``ActRequest``, ``Observation`` (one) and
    ``ObservationBatch``. The options are the contract's (``options``, by default
    ``seerl.act_contract.ACT_OPTIONS``), each described by its kind.
    """
    max_batch = settings.max_batch
    one, batch = _ref("Observation"), _ref("ObservationBatch")
    # `params` follows the strategy in force: the one named, else the server's default.
    by_strategy: list[Schema] = [
        {
            "properties": {"strategy": {"const": name}, "params": params_schema(name)},
            "required": ["strategy"],
        }
        for name in loaded.strategies
    ]
    by_strategy.append(
        {
            "properties": {"strategy": _NULL, "params": params_schema(loaded.default_strategy)},
        }
    )
    by_kind = _option_schemas(loaded, settings)
    auto_on = settings.feedback_token_bytes() is not None
    if auto_on:  # strategy "auto": no params, no members, an episode (server.auto)
        by_strategy.append(
            {
                "properties": {"strategy": {"const": AUTO}, "params": _NULL, "members": _NULL},
                "required": ["strategy", "episode"],
            }
        )
    episode = {
        "anyOf": [{"type": "string", "pattern": EPISODE_PATTERN}, _NULL],
        "description": "the episode this request belongs to: under strategy 'auto' (or, with "
        "--default auto, no strategy) the episode is served by one candidate, named in the "
        "answer, and its return is reported to POST /episodes/{id}; with a named strategy it "
        "is not counted",
    }
    request = {
        "title": "ActRequest",
        "description": "Exactly one of `observation` (one) or `observations` (a batch). In "
        "msgpack an array may also be a map {__ndarray__: true, dtype, shape, data: bin}.",
        "type": "object",
        "additionalProperties": False,
        "properties": {
            "observation": _nullable(one),
            "observations": _nullable(batch),
            **{option.name: by_kind[option.kind](option) for option in options},
            "episode": episode,
        },
        "allOf": [
            {
                "oneOf": [
                    {
                        "required": ["observation"],
                        "properties": {"observation": one, "observations": _NULL},
                    },
                    {
                        "required": ["observations"],
                        "properties": {"observations": batch, "observation": _NULL},
                    },
                ]
            },
            {"anyOf": by_strategy},
        ],
    }
    return {
        "ActRequest": request,
        "Observation": observation_schema(
            loaded.observation_space, max_abs=settings.max_observation_abs
        ),
        "ObservationBatch": {
            "type": "array",
            "minItems": 1,
            "maxItems": max_batch,
            "items": one,
            "description": f"a batch of 1..{max_batch} observations (leading axis N)",
        },
    }


_ACT_ERRORS = {
    400: "malformed JSON/msgpack body",
    401: "missing or wrong API key (when one is configured)",
    413: "body larger than the server's limit",
    415: "unsupported Content-Type",
    422: "the request does not fit the bundle (shape, dtype, strategy, members, params)",
    503: "not ready, or too many requests in flight (see Retry-After)",
}


def act_operation() -> tuple[Schema, dict[str, Schema]]:
    """The ``POST /act`` operation (answered by ``server.routes.act.ActFastPath``, not a FastAPI
    route) and the component schemas it names: the generic request body of the contract
    (``server.schemas.ActRequest``), the answer and the error body."""
    components = {
        name: model.model_json_schema(ref_template="#/components/schemas/{model}")
        for name, model in (
            ("ActRequest", ActRequest),
            ("ActResponse", ActResponse),
            ("ErrorResponse", ErrorResponse),
        )
    }
    body = {"schema": _ref("ActRequest")}
    answer = {"schema": _ref("ActResponse")}
    responses: Schema = {"200": {"description": "the ensemble's answer", "content": {JSON: answer}}}
    for code, text in _ACT_ERRORS.items():
        responses[str(code)] = {
            "description": text,
            "content": {JSON: {"schema": _ref("ErrorResponse")}},
        }
    operation = {
        "tags": ["act"],
        "summary": "Ensemble action for one observation or a batch",
        "description": "Send `observation` (one) or `observations` (a batch); choose the "
        "strategy, params, members, sampling and seed per request. The answer names the bundle "
        "that produced it.",
        "operationId": "act_act_post",
        "requestBody": {
            "required": True,
            "description": "JSON, or application/msgpack with the same keys (arrays as "
            "{__ndarray__: true, dtype, shape, data: bin}); the answer uses the same type.",
            "content": {JSON: body, MSGPACK: copy.deepcopy(body)},
        },
        "responses": responses,
    }
    return operation, components


def with_act(base: Schema) -> Schema:
    """``base`` (FastAPI's document of the routes) with the ``POST /act`` operation."""
    document = copy.deepcopy(base)
    operation, components = act_operation()
    document.setdefault("components", {}).setdefault("schemas", {}).update(components)
    document["paths"]["/act"] = {"post": operation}
    return document


def bundle_openapi(base: Schema, loaded: ServedEnsemble, settings: ServerSettings) -> Schema:
    """``base`` (FastAPI's document) with ``POST /act`` described for ``loaded``."""
    document = with_act(base)
    document["components"].setdefault("schemas", {}).update(act_schemas(loaded, settings))
    operation = document["paths"]["/act"]["post"]
    body = {"schema": _ref("ActRequest")}
    operation["requestBody"]["content"] = {JSON: body, MSGPACK: copy.deepcopy(body)}
    ok = operation["responses"]["200"]["content"]
    ok[MSGPACK] = copy.deepcopy(ok[JSON])  # the answer uses the request's type
    members = list(loaded.member_indices)
    document["info"]["description"] += (
        f"\n\nServing bundle `{loaded.id}` ({loaded.kind} actions, members {members}). Bodies "
        f"over {settings.max_body_bytes} bytes are refused with 413."
    )
    _model_onnx_parameters(document, loaded)
    _declare_security(document, settings)
    return document


def _model_onnx_parameters(document: Schema, loaded: ServedEnsemble) -> None:
    """``GET /model.onnx``'s query as the handler reads it: ``strategy`` one of the bundle's
    strategies that export as a graph, ``members`` its loaded snapshot indices."""
    operation = document["paths"].get("/model.onnx", {}).get("get")
    if operation is None:
        return
    exportable = [name for name in loaded.strategies if name in GRAPH_KERNELS]
    for parameter in operation.get("parameters", []):
        if parameter["name"] == "strategy":
            parameter["schema"] = _nullable({"type": "string", "enum": exportable})
            parameter["description"] = (
                f"one of {exportable}; default: the bundle's default answer (a strategy named "
                "without members combines the selected members, as POST /act does)"
            )
        elif parameter["name"] == "members":
            indices = [str(i) for i in loaded.member_indices]
            items = {"type": "string", "pattern": "^[0-9]+(,[0-9]+)*$"}
            parameter["schema"] = _nullable({"type": "array", "items": items})
            parameter["description"] = (
                f"snapshot indices of {indices}, repeated or comma-separated (e.g. 2,3); "
                "default: the bundle's"
            )


def _declare_security(document: Schema, settings: ServerSettings) -> None:
    """The API key (/act, /info, /model.onnx) and the admin bearer token, where this server
    requires them."""
    schemes: Schema = {}
    if settings.api_key_bytes():
        schemes["ApiKey"] = {"type": "apiKey", "in": "header", "name": "X-API-Key"}
        for path, method in (("/act", "post"), ("/info", "get"), ("/model.onnx", "get")):
            operation = document["paths"][path][method]
            operation["security"] = [{"ApiKey": []}]
            operation["responses"].setdefault(
                "401",
                {
                    "description": "missing or wrong API key",
                    "content": {JSON: {"schema": _ref("ErrorResponse")}},
                },
            )
    if settings.token_bytes() and "/admin/reload" in document["paths"]:
        schemes["AdminToken"] = {"type": "http", "scheme": "bearer"}
        document["paths"]["/admin/reload"]["post"]["security"] = [{"AdminToken": []}]
    if schemes:
        document["components"]["securitySchemes"] = schemes


def install_openapi(app: FastAPI) -> None:
    """Serve the bundle's document at ``/openapi.json`` (and ``/docs``), rebuilt per bundle."""
    generic: Callable[[], Schema] = app.openapi  # FastAPI's own, cached on first use
    cached: tuple[ServedEnsemble, Schema] | None = None

    def openapi() -> Schema:
        nonlocal cached
        state: ServerState = app.state.seerl
        loaded = state.runtime.current
        if loaded is None:
            return with_act(generic())
        if cached is None or cached[0] is not loaded:
            cached = (loaded, bundle_openapi(generic(), loaded, state.settings))
        return cached[1]

    app.openapi = openapi  # type: ignore[method-assign]  # FastAPI's documented override
