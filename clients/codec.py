"""Request/response bodies for the server's two content types (docs/architecture.md): JSON and msgpack.

JSON carries arrays as nested lists. msgpack carries them as raw bytes with dtype and shape,
``{"__ndarray__": true, "dtype": "uint8", "shape": [4, 84, 84], "data": b"..."}`` (C order,
little-endian), which is what makes a 4x84x84 Atari frame cheap to send. Decoding accepts both
forms everywhere, so a server that answers with plain lists is understood too.
"""

from __future__ import annotations

import json
from typing import Any, Literal

import msgpack
import numpy as np

from seerl.arrays import array_from_map, array_to_map, is_array_map

Codec = Literal["json", "msgpack"]
CODECS: dict[str, str] = {"json": "application/json", "msgpack": "application/msgpack"}


def check_codec(codec: str) -> Codec:
    if codec not in CODECS:
        raise ValueError(f"unknown codec {codec!r}; choose from {sorted(CODECS)}")
    return codec  # type: ignore[return-value]


def _to_plain(value: Any) -> Any:
    """numpy scalars/arrays -> Python lists and numbers, recursively (for JSON)."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {k: _to_plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_to_plain(v) for v in value]
    return value


def _pack_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return array_to_map(value)
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot encode {type(value).__name__} as msgpack")


def _unpack_hook(obj: dict) -> Any:
    return array_from_map(obj).copy() if is_array_map(obj) else obj


def encode(body: dict, codec: Codec) -> bytes:
    """A request body in ``codec``; numpy arrays become lists (JSON) or raw bytes (msgpack)."""
    if codec == "json":
        return json.dumps(_to_plain(body), allow_nan=False).encode()
    return msgpack.packb(body, default=_pack_default, use_bin_type=True)


def decode(data: bytes | str, codec: Codec) -> Any:
    """A response body; msgpack ndarray maps come back as numpy arrays."""
    if codec == "json" or isinstance(data, str):
        return json.loads(data)
    return msgpack.unpackb(data, object_hook=_unpack_hook, raw=False)


def decode_response(data: bytes, content_type: str | None) -> Any:
    """Decode by the response's own content type (errors may come back as JSON either way)."""
    if content_type and "msgpack" in content_type:
        return decode(data, "msgpack")
    return decode(data, "json")
