"""Request/response codecs: JSON and msgpack (docs/architecture.md).

msgpack carries numpy arrays as raw bytes with their dtype and shape, as a map::

    {"__ndarray__": true, "dtype": "uint8", "shape": [4, 84, 84], "data": <bin, C order>}

``dtype`` is a numpy dtype string (``"uint8"``, ``"float32"``, ``"<f4"`` ...); only booleans,
integers and floats are accepted, and ``len(data)`` must equal ``prod(shape) * itemsize``. Plain
msgpack arrays (lists) are accepted too. Responses to msgpack requests encode their arrays the same
way (little-endian), so a client decodes both directions with one hook. JSON carries nested lists;
``NaN``/``Infinity`` literals parse (and are then refused by validation with a clear message).
"""

from __future__ import annotations

import json
from typing import Any

import msgpack
import numpy as np

from seerl.arrays import NDARRAY_KEY, array_from_map, array_to_map

JSON = "application/json"
MSGPACK = "application/msgpack"
# Media types accepted as msgpack (there is no single registered one).
MSGPACK_TYPES = frozenset(
    {MSGPACK, "application/x-msgpack", "application/vnd.msgpack", "application/vnd.msgpack+binary"}
)
JSON_TYPES = frozenset({JSON, "text/json"})
ACCEPTED_TYPES = (JSON, MSGPACK, "application/x-msgpack")


class CodecError(ValueError):
    """A body that cannot be decoded; ``status`` is the HTTP status to answer with."""

    def __init__(self, message: str, status: int = 400) -> None:
        super().__init__(message)
        self.status = status


def media_type(content_type: str | None) -> str:
    """The codec for a Content-Type header: JSON or MSGPACK; missing means JSON.

    Raises CodecError(415) for anything else, naming the accepted types.
    """
    if not content_type:
        return JSON
    base = content_type.split(";", 1)[0].strip().lower()
    if base in JSON_TYPES or (base.startswith("application/") and base.endswith("+json")):
        return JSON
    if base in MSGPACK_TYPES:
        return MSGPACK
    raise CodecError(
        f"unsupported Content-Type {base!r}; send one of {list(ACCEPTED_TYPES)}", status=415
    )


def _ndarray_from_map(obj: dict) -> np.ndarray:
    try:
        return array_from_map(obj)
    except ValueError as exc:
        raise CodecError(str(exc)) from None


def _msgpack_hook(obj: dict) -> Any:
    if obj.get(NDARRAY_KEY) is True:
        return _ndarray_from_map(obj)
    return obj


def decode(body: bytes, codec: str) -> dict[str, Any]:
    """Body bytes -> a dict of request keys; arrays stay numpy (msgpack) or lists (JSON)."""
    if not body:
        raise CodecError(
            f"empty body: expected a {codec} object with 'observation' or 'observations'"
        )
    try:
        if codec == MSGPACK:
            payload = msgpack.unpackb(
                body, raw=False, object_hook=_msgpack_hook, strict_map_key=True
            )
        else:
            payload = json.loads(body)
    except CodecError:
        raise
    except RecursionError:
        raise CodecError(f"malformed {codec} body: nested too deeply") from None
    except Exception as exc:  # json/msgpack raise several types (ValueError, ExtraData, StackError)
        raise CodecError(f"malformed {codec} body: {type(exc).__name__}: {exc}"[:500]) from None
    if not isinstance(payload, dict):
        raise CodecError(
            f"the {codec} body must be an object (map) with 'observation' or 'observations', "
            f"got {type(payload).__name__}"
        )
    return payload


def _to_json(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot encode {type(obj).__name__} as JSON")


def _to_msgpack(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return array_to_map(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot encode {type(obj).__name__} as msgpack")


def encode(payload: Any, codec: str) -> bytes:
    """A response payload (dicts, lists, numbers, numpy arrays) -> body bytes."""
    if codec == MSGPACK:
        return msgpack.packb(payload, default=_to_msgpack, use_bin_type=True)
    return json.dumps(payload, default=_to_json, separators=(",", ":"), allow_nan=False).encode()


def error_body(status: int, detail: str, codec: str = JSON) -> bytes:
    """The body of every error answer, ``{"detail": ..., "status": ...}``, in ``codec``.

    The JSON form is byte for byte what FastAPI's JSONResponse makes of the same dict.
    """
    payload = {"detail": detail, "status": status}
    if codec == MSGPACK:
        return msgpack.packb(payload, use_bin_type=True)
    return json.dumps(payload, ensure_ascii=False, allow_nan=False, separators=(",", ":")).encode()
