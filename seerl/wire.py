"""The bodies of ``/act`` and the other routes on the wire, JSON and msgpack, for the server and the
clients alike. Both codecs are msgspec's.

- **JSON** carries arrays as nested lists. ``NaN``/``Infinity`` literals are not JSON; a body
  holding them still parses (with the standard library, on that error path only), so that
  validation refuses the value with a message naming the field.
- **msgpack** carries numpy arrays as raw bytes with their dtype and shape, as a map::

      {"__ndarray__": true, "dtype": "uint8", "shape": [4, 84, 84], "data": <bin, C order>}

  (``seerl.arrays``), which is what makes a 4x84x84 Atari frame cheap to send. Plain msgpack
  arrays (lists) are accepted too. Answers to msgpack requests encode their arrays the same way
  (little-endian), so each side decodes both directions with one rule.

Codecs are named by media type (:data:`JSON`, :data:`MSGPACK`) or, on the clients' side, by
``"json"`` / ``"msgpack"`` (:data:`CODECS`).
"""

from __future__ import annotations

import json
from typing import Any, Literal

import msgspec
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

Codec = Literal["json", "msgpack"]
CODECS: dict[str, str] = {"json": JSON, "msgpack": MSGPACK}


class CodecError(ValueError):
    """A body that cannot be decoded; ``status`` is the HTTP status to answer with."""

    def __init__(self, message: str, status: int = 400) -> None:
        super().__init__(message)
        self.status = status


def check_codec(codec: str) -> Codec:
    """A client's codec name, ``"json"`` or ``"msgpack"``."""
    if codec not in CODECS:
        raise ValueError(f"unknown codec {codec!r}; choose from {sorted(CODECS)}")
    return codec  # type: ignore[return-value]


def media_type(content_type: str | None) -> str:
    """The codec of a Content-Type header: :data:`JSON` or :data:`MSGPACK`; missing means JSON.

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


def _media(codec: str) -> str:
    return CODECS.get(codec, codec)


def _to_json(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot encode {type(value).__name__} as JSON")


def _to_msgpack(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return array_to_map(value)
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot encode {type(value).__name__} as msgpack")


_JSON_ENCODER = msgspec.json.Encoder(enc_hook=_to_json)
_MSGPACK_ENCODER = msgspec.msgpack.Encoder(enc_hook=_to_msgpack)
_JSON_DECODER = msgspec.json.Decoder()
_MSGPACK_DECODER = msgspec.msgpack.Decoder()


def encode(payload: Any, codec: str) -> bytes:
    """A payload (dicts, lists, numbers, strings, numpy arrays and scalars) -> body bytes;
    ``codec`` a media type or a codec name. A float that is not finite is refused."""
    if _media(codec) == MSGPACK:
        return _MSGPACK_ENCODER.encode(payload)
    data = _JSON_ENCODER.encode(payload)
    if b"null" in data and _has_nonfinite(payload):  # msgspec writes NaN as null
        raise ValueError("Out of range float values are not JSON compliant")
    return data


def _has_nonfinite(value: Any) -> bool:
    if isinstance(value, float):
        return value != value or value in (float("inf"), float("-inf"))
    if isinstance(value, np.ndarray | np.generic):
        array = np.asarray(value)
        return array.dtype.kind == "f" and not bool(np.isfinite(array).all())
    if isinstance(value, dict):
        return any(_has_nonfinite(v) for v in value.values())
    if isinstance(value, list | tuple):
        return any(_has_nonfinite(v) for v in value)
    return False


def _arrays(value: Any, copy: bool) -> Any:
    """Every ``__ndarray__`` map inside ``value`` as a numpy array (a copy with ``copy``, else a
    read-only view of the message's bytes); other values as they are. Map keys must be strings."""
    if isinstance(value, dict):
        if value.get(NDARRAY_KEY) is True:
            try:
                array = array_from_map(value)
            except ValueError as exc:
                raise CodecError(str(exc)) from None
            return array.copy() if copy else array
        for key, item in value.items():
            if type(key) is not str:
                raise CodecError(
                    f"malformed msgpack body: map keys must be strings, got {key!r:.40}"
                )
            if isinstance(item, dict | list):
                value[key] = _arrays(item, copy)
        return value
    if value and isinstance(value[0], dict | list):  # a list of numbers is left alone
        for k, item in enumerate(value):
            if isinstance(item, dict | list):
                value[k] = _arrays(item, copy)
    return value


def decode(body: bytes | str, codec: str, *, copy: bool = False) -> Any:
    """Body bytes -> Python values; arrays come back numpy (msgpack) or as lists (JSON).

    ``codec`` a media type or a codec name; a ``str`` body is JSON (a WebSocket text frame).
    Raises CodecError(400) for a body that is not what ``codec`` says.
    """
    media = JSON if isinstance(body, str) else _media(codec)
    try:
        if media == MSGPACK and not isinstance(body, str):
            return _arrays(_MSGPACK_DECODER.decode(body), copy)
        try:
            return _JSON_DECODER.decode(body)
        except msgspec.DecodeError:  # NaN/Infinity literals, or malformed: the stdlib says which
            return json.loads(body)
    except CodecError:
        raise
    except RecursionError:
        raise CodecError(f"malformed {media} body: nested too deeply") from None
    except Exception as exc:  # msgspec and json raise several types
        raise CodecError(f"malformed {media} body: {type(exc).__name__}: {exc}"[:500]) from None


def decode_object(body: bytes, codec: str) -> dict[str, Any]:
    """A request body: it must be an object (map); CodecError(400) saying so otherwise."""
    if not body:
        raise CodecError(
            f"empty body: expected a {_media(codec)} object with 'observation' or 'observations'"
        )
    payload = decode(body, codec)
    if not isinstance(payload, dict):
        raise CodecError(
            f"the {_media(codec)} body must be an object (map) with 'observation' or "
            f"'observations', got {type(payload).__name__}"
        )
    return payload


def decode_response(data: bytes, content_type: str | None) -> Any:
    """An answer, by its own content type (errors may come back as JSON either way); arrays are
    the caller's to keep (copies)."""
    codec = MSGPACK if content_type and "msgpack" in content_type else JSON
    return decode(data, codec, copy=True)


def error_body(status: int, detail: str, codec: str = JSON) -> bytes:
    """The body of every error answer, ``{"detail": ..., "status": ...}``, in ``codec``.

    The JSON form is byte for byte what FastAPI's JSONResponse makes of the same dict.
    """
    payload = {"detail": detail, "status": status}
    if _media(codec) == MSGPACK:
        return _MSGPACK_ENCODER.encode(payload)
    return json.dumps(payload, ensure_ascii=False, allow_nan=False, separators=(",", ":")).encode()
