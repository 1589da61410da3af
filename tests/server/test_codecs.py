"""Codecs: msgpack ndarray maps round-trip every accepted dtype; content types map to codecs."""

from __future__ import annotations

import json

import msgpack
import numpy as np
import pytest

from seerl.arrays import array_from_map
from server.codecs import (
    JSON,
    MSGPACK,
    CodecError,
    decode,
    encode,
    media_type,
)
from tests.server.conftest import pack_array


@pytest.mark.parametrize(
    "dtype", ["uint8", "int8", "int16", "int32", "int64", "float16", "float32", "float64", "bool"]
)
@pytest.mark.parametrize("shape", [(), (3,), (2, 3), (4, 84, 84), (0, 3)])
def test_ndarray_round_trip(dtype, shape):
    rng = np.random.default_rng(0)
    arr = (rng.random(shape) * 100).astype(dtype)
    packed = msgpack.packb({"observation": pack_array(arr)}, use_bin_type=True)
    back = decode(packed, MSGPACK)["observation"]
    assert back.dtype == arr.dtype and back.shape == arr.shape
    np.testing.assert_array_equal(back, arr)


def test_big_endian_input_is_read_and_answers_are_little_endian():
    arr = np.arange(6, dtype=">f4").reshape(2, 3)
    obj = {"__ndarray__": True, "dtype": ">f4", "shape": [2, 3], "data": arr.tobytes()}
    np.testing.assert_array_equal(array_from_map(obj), arr)
    out = msgpack.unpackb(encode({"a": arr}, MSGPACK))["a"]
    assert out["dtype"] == "float32"
    np.testing.assert_array_equal(np.frombuffer(out["data"], "<f4").reshape(2, 3), arr)


def test_encode_json_and_msgpack_payloads():
    payload = {
        "actions": np.array([[0.5], [1.0]], np.float32),
        "agreement": np.float64(0.25),
        "members": [1, 2],
    }
    assert json.loads(encode(payload, JSON)) == {
        "actions": [[0.5], [1.0]],
        "agreement": 0.25,
        "members": [1, 2],
    }
    back = msgpack.unpackb(
        encode(payload, MSGPACK),
        object_hook=lambda o: array_from_map(o) if o.get("__ndarray__") else o,
    )
    np.testing.assert_array_equal(back["actions"], payload["actions"])
    assert back["agreement"] == 0.25 and back["members"] == [1, 2]


def test_encode_refuses_nan_in_json():
    with pytest.raises(ValueError):
        encode({"a": float("nan")}, JSON)


@pytest.mark.parametrize(
    ("header", "codec"),
    [
        (None, JSON),
        ("", JSON),
        ("application/json", JSON),
        ("application/json; charset=utf-8", JSON),
        ("Application/JSON", JSON),
        ("application/problem+json", JSON),
        ("application/msgpack", MSGPACK),
        ("application/x-msgpack", MSGPACK),
        ("application/vnd.msgpack", MSGPACK),
    ],
)
def test_media_types(header, codec):
    assert media_type(header) == codec


@pytest.mark.parametrize(
    "header", ["text/plain", "application/xml", "multipart/form-data", "image/png"]
)
def test_unsupported_media_types_are_415(header):
    with pytest.raises(CodecError) as info:
        media_type(header)
    assert info.value.status == 415 and "application/msgpack" in str(info.value)
