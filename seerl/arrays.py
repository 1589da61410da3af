"""numpy arrays as msgpack maps: the wire form of POST /act's msgpack bodies, shared by the server and the clients.

An array travels as ``{"__ndarray__": true, "dtype": "uint8", "shape": [4, 84, 84], "data": <bin>}``
(C order, little-endian), which is what makes a 4x84x84 Atari frame cheap to send. Only booleans,
integers and floats are accepted, and ``len(data)`` must equal ``prod(shape) * itemsize``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

NDARRAY_KEY = "__ndarray__"
MAX_NDIM = 16


def array_to_map(array: np.ndarray) -> dict[str, Any]:
    """One array as its msgpack map (0-d arrays stay 0-d)."""
    arr = array if array.flags.c_contiguous else array.copy(order="C")
    if arr.dtype.byteorder == ">":
        arr = arr.astype(arr.dtype.newbyteorder("<"))
    return {
        NDARRAY_KEY: True,
        "dtype": arr.dtype.name,
        "shape": list(arr.shape),
        "data": arr.tobytes(),
    }


def is_array_map(obj: Any) -> bool:
    return isinstance(obj, dict) and obj.get(NDARRAY_KEY) is True


def array_from_map(obj: dict) -> np.ndarray:
    """Inverse of :func:`array_to_map`; ``ValueError`` saying what was expected otherwise.

    The array is read-only, backed by the message's bytes (no copy).
    """
    try:
        dtype = np.dtype(obj["dtype"])
        shape = tuple(obj["shape"])
        data = obj["data"]
    except (KeyError, TypeError) as exc:
        raise ValueError(
            "an __ndarray__ map needs 'dtype' (e.g. 'uint8'), 'shape' (list of ints) and "
            f"'data' (bytes): {exc}"
        ) from None
    if dtype.kind not in "biuf" or dtype.hasobject:
        raise ValueError(
            f"__ndarray__ dtype {dtype.str!r}: expected a bool, integer or float dtype"
        )
    if len(shape) > MAX_NDIM or not all(
        isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape
    ):
        raise ValueError(f"__ndarray__ shape {list(shape)!r}: expected a list of ints >= 0")
    if not isinstance(data, bytes | bytearray | memoryview):
        raise ValueError("__ndarray__ 'data' must be msgpack bin (raw bytes in C order)")
    expected = math.prod(shape) * dtype.itemsize
    if len(data) != expected:
        raise ValueError(
            f"__ndarray__ data has {len(data)} bytes; shape {list(shape)} of {dtype.name} needs "
            f"{expected}"
        )
    return np.frombuffer(data, dtype=dtype).reshape(shape)  # an explicit ">f4" is honoured
