"""The wire codecs (seerl.wire, the server's and the clients'): msgpack ndarray maps round-trip
every accepted dtype, JSON keeps its meaning, content types map to codecs, and what cannot be
decoded is a CodecError that says why."""

from __future__ import annotations

import json
import re

import msgpack
import numpy as np
import pytest

from seerl.arrays import array_from_map
from seerl.wire import (
    JSON,
    MSGPACK,
    CodecError,
    decode,
    decode_object,
    decode_response,
    encode,
    error_body,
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
    back = decode_object(packed, MSGPACK)["observation"]
    assert not back.flags.writeable  # a view of the message's bytes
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


def test_the_clients_get_arrays_of_their_own():
    body = encode({"actions": np.array([1.0, -2.0], np.float32)}, "msgpack")
    back = decode_response(body, MSGPACK)["actions"]
    assert back.flags.writeable and back.dtype == np.float32
    np.testing.assert_array_equal(back, [1.0, -2.0])
    error = b'{"detail":"x","status":422}'
    assert decode_response(error, "application/json") == {"detail": "x", "status": 422}


def test_json_keeps_its_meaning():
    payload = {"a": [1, 2.5, -3e-9], "s": 'é\u2028"', "n": None, "b": True, "big": 2**70}
    assert json.loads(encode(payload, JSON)) == payload
    assert decode(json.dumps(payload).encode(), JSON) == payload
    assert decode(json.dumps(payload), "json") == payload  # a WebSocket text frame


def test_nan_literals_parse_so_that_validation_can_name_the_field():
    assert decode_object(b'{"observation": [NaN, Infinity]}', JSON)["observation"][1] == float(
        "inf"
    )


@pytest.mark.parametrize(
    ("body", "codec", "words"),
    [
        (b"", JSON, "empty body"),
        (b"[1, 2]", JSON, "must be an object (map)"),
        (b'{"observation": [1,', JSON, "malformed application/json body"),
        (b"[" * 100_000 + b"]" * 100_000, JSON, "malformed application/json body"),
        (msgpack.packb([1, 2]), MSGPACK, "must be an object (map)"),
        (msgpack.packb({"a": 1}) + b"\x00", MSGPACK, "malformed application/msgpack body"),
        (b"\xc1", MSGPACK, "malformed application/msgpack body"),
        (
            msgpack.packb({"observation": {"__ndarray__": True, "dtype": "f4", "shape": [3],
                                           "data": b"\x00" * 4}}, use_bin_type=True),
            MSGPACK,
            "needs 12",
        ),
        (
            msgpack.packb({"observation": {"__ndarray__": True, "dtype": "O", "shape": [1],
                                           "data": b"\x00" * 8}}, use_bin_type=True),
            MSGPACK,
            "expected a bool, integer or float dtype",
        ),
    ],
)  # fmt: skip
def test_what_cannot_be_decoded_says_why(body, codec, words):
    with pytest.raises(CodecError, match=re.escape(words)) as info:
        decode_object(body, codec)
    assert info.value.status == 400


def test_error_bodies_are_what_fastapi_writes():
    from fastapi.responses import JSONResponse

    detail = "unknown strategy 'x\u00e9'; choose from ['average']"
    assert error_body(422, detail) == JSONResponse({"detail": detail, "status": 422}).body
    assert msgpack.unpackb(error_body(422, detail, MSGPACK)) == {"detail": detail, "status": 422}
