"""Bad input never yields a 5xx: each case gets a 4xx whose message says what was expected."""

from __future__ import annotations

import json

import msgpack
import numpy as np
import pytest

from tests.server.conftest import pack_array

OK3 = [0.1, 0.2, 0.3]  # a valid squashed_gaussian observation, shape (3,)
MP = "application/msgpack"


def j(obj) -> bytes:
    return json.dumps(obj).encode()


def mp(obj) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def nd(dtype: str, shape: list[int], data: bytes) -> dict:
    return {"__ndarray__": True, "dtype": dtype, "shape": shape, "data": data}


# (id, case, content type, body, status, substring of the message)
BAD = [
    # --- body and codec
    ("empty-body", "squashed_gaussian", "application/json", b"", 400, "empty body"),
    (
        "malformed-json",
        "squashed_gaussian",
        "application/json",
        b'{"observation": [1,',
        400,
        "malformed",
    ),
    (
        "json-not-object",
        "squashed_gaussian",
        "application/json",
        j([1, 2, 3]),
        400,
        "must be an object",
    ),
    ("json-string", "squashed_gaussian", "application/json", j("hello"), 400, "must be an object"),
    ("json-null", "squashed_gaussian", "application/json", b"null", 400, "must be an object"),
    (
        "bad-utf8",
        "squashed_gaussian",
        "application/json",
        b'{"observation": "\xff\xfe"}',
        400,
        "malformed",
    ),
    (
        "deep-json",
        "squashed_gaussian",
        "application/json",
        b"[" * 100_000 + b"]" * 100_000,
        400,
        "malformed",
    ),
    (
        "trailing-json",
        "squashed_gaussian",
        "application/json",
        b'{"observation": [1,2,3]} x',
        400,
        "malformed",
    ),
    ("malformed-msgpack", "squashed_gaussian", MP, b"\xc1\xc1\xc1", 400, "malformed"),
    ("truncated-msgpack", "squashed_gaussian", MP, mp({"observation": OK3})[:-3], 400, "malformed"),
    ("msgpack-not-map", "squashed_gaussian", MP, mp([1, 2]), 400, "must be an object"),
    ("msgpack-int-keys", "squashed_gaussian", MP, mp({1: 2}), 400, "malformed"),
    (
        "form-content-type",
        "squashed_gaussian",
        "application/x-www-form-urlencoded",
        b"a=1",
        415,
        "application/json",
    ),
    (
        "text-content-type",
        "squashed_gaussian",
        "text/plain",
        j({"observation": OK3}),
        415,
        "unsupported Content-Type",
    ),
    (
        "xml-content-type",
        "squashed_gaussian",
        "application/xml",
        b"<a/>",
        415,
        "application/msgpack",
    ),
    # --- ndarray maps
    (
        "nd-bad-dtype",
        "squashed_gaussian",
        MP,
        mp({"observation": nd("foo", [3], b"\0" * 12)}),
        400,
        "dtype",
    ),
    (
        "nd-object-dtype",
        "squashed_gaussian",
        MP,
        mp({"observation": nd("O", [3], b"\0" * 24)}),
        400,
        "bool, integer or float",
    ),
    (
        "nd-string-dtype",
        "squashed_gaussian",
        MP,
        mp({"observation": nd("<U3", [1], b"\0" * 12)}),
        400,
        "bool, integer or float",
    ),
    (
        "nd-complex",
        "squashed_gaussian",
        MP,
        mp({"observation": nd("complex64", [3], b"\0" * 24)}),
        400,
        "bool, integer or float",
    ),
    (
        "nd-short-data",
        "squashed_gaussian",
        MP,
        mp({"observation": nd("float32", [3], b"\0" * 8)}),
        400,
        "needs 12",
    ),
    (
        "nd-negative-shape",
        "squashed_gaussian",
        MP,
        mp({"observation": nd("float32", [-3], b"")}),
        400,
        "ints >= 0",
    ),
    (
        "nd-float-shape",
        "squashed_gaussian",
        MP,
        mp({"observation": nd("float32", [1.5], b"")}),
        400,
        "ints >= 0",
    ),
    (
        "nd-missing-data",
        "squashed_gaussian",
        MP,
        mp({"observation": {"__ndarray__": True, "dtype": "uint8", "shape": [3]}}),
        400,
        "'data'",
    ),
    (
        "nd-data-not-bytes",
        "squashed_gaussian",
        MP,
        mp({"observation": nd("uint8", [3], "abc")}),
        400,
        "bin",
    ),
    (
        "nd-too-many-dims",
        "squashed_gaussian",
        MP,
        mp({"observation": nd("uint8", [1] * 40, b"\0")}),
        400,
        "ints >= 0",
    ),
    (
        "nd-wrong-shape",
        "squashed_gaussian",
        MP,
        mp({"observation": pack_array(np.zeros(4, np.float32))}),
        422,
        "expected (3,)",
    ),
    (
        "nd-nan",
        "squashed_gaussian",
        MP,
        mp({"observation": pack_array(np.array([0, np.nan, 0], np.float32))}),
        422,
        "finite",
    ),
    (
        "nd-float-image",
        "cnn_categorical",
        MP,
        mp({"observation": pack_array(np.full((4, 84, 84), 0.5))}),
        422,
        "integers",
    ),
    (
        "nd-image-wrong-shape",
        "cnn_categorical",
        MP,
        mp({"observation": pack_array(np.zeros((4, 84, 83), np.uint8))}),
        422,
        "(4, 84, 84)",
    ),
    (
        "nd-image-out-of-range",
        "cnn_categorical",
        MP,
        mp({"observation": pack_array(np.full((4, 84, 84), 300, np.int16))}),
        422,
        "[0, 255]",
    ),
    # --- observation / observations
    (
        "neither",
        "squashed_gaussian",
        "application/json",
        j({"strategy": "average"}),
        422,
        "exactly one of",
    ),
    (
        "both",
        "squashed_gaussian",
        "application/json",
        j({"observation": OK3, "observations": [OK3]}),
        422,
        "both",
    ),
    (
        "null-observation",
        "squashed_gaussian",
        "application/json",
        j({"observation": None}),
        422,
        "exactly one of",
    ),
    (
        "wrong-shape",
        "squashed_gaussian",
        "application/json",
        j({"observation": [1, 2]}),
        422,
        "expected (3,)",
    ),
    (
        "scalar-for-vector",
        "squashed_gaussian",
        "application/json",
        j({"observation": 1.0}),
        422,
        "expected (3,)",
    ),
    (
        "batch-wrong-shape",
        "squashed_gaussian",
        "application/json",
        j({"observations": [[1, 2]]}),
        422,
        "(N, 3)",
    ),
    (
        "batch-not-batched",
        "squashed_gaussian",
        "application/json",
        j({"observations": OK3}),
        422,
        "(N, 3)",
    ),
    (
        "batch-scalar",
        "squashed_gaussian",
        "application/json",
        j({"observations": 3}),
        422,
        "scalar",
    ),
    (
        "empty-batch",
        "squashed_gaussian",
        "application/json",
        j({"observations": []}),
        422,
        "empty batch",
    ),
    (
        "ragged",
        "squashed_gaussian",
        "application/json",
        j({"observations": [[1, 2, 3], [1, 2]]}),
        422,
        "rectangular",
    ),
    (
        "strings",
        "squashed_gaussian",
        "application/json",
        j({"observation": ["a", "b", "c"]}),
        422,
        "numbers",
    ),
    (
        "string-observation",
        "squashed_gaussian",
        "application/json",
        j({"observation": "1,2,3"}),
        422,
        "must be an array",
    ),
    (
        "dict-observation",
        "squashed_gaussian",
        "application/json",
        j({"observation": {"x": 1}}),
        422,
        "must be an array",
    ),
    (
        "nested-null",
        "squashed_gaussian",
        "application/json",
        j({"observation": [1, None, 3]}),
        422,
        "numbers",
    ),
    (
        "nan-literal",
        "squashed_gaussian",
        "application/json",
        b'{"observation": [1, NaN, 3]}',
        422,
        "finite",
    ),
    (
        "inf-literal",
        "squashed_gaussian",
        "application/json",
        b'{"observations": [[1, 2, Infinity]]}',
        422,
        "finite",
    ),
    (
        "overflow-float32",
        "squashed_gaussian",
        "application/json",
        j({"observation": [1e300, 0, 0]}),
        422,
        "finite",
    ),
    (
        "huge-int",
        "squashed_gaussian",
        "application/json",
        j({"observation": [2**80, 0, 0]}),
        422,
        "numbers",
    ),
    (
        "too-big-batch",
        "squashed_gaussian",
        "application/json",
        j({"observations": [OK3] * 1025}),
        422,
        "limit of 1024",
    ),
    (
        "discrete-obs-float",
        "qvalues",
        "application/json",
        j({"observation": 2.5}),
        422,
        "integer in [0, 7)",
    ),
    (
        "discrete-obs-out-of-range",
        "qvalues",
        "application/json",
        j({"observations": [1, 7]}),
        422,
        "integer in [0, 7)",
    ),
    (
        "discrete-obs-negative",
        "qvalues",
        "application/json",
        j({"observation": -1}),
        422,
        "integer in [0, 7)",
    ),
    (
        "discrete-obs-list",
        "qvalues",
        "application/json",
        j({"observation": [1]}),
        422,
        "expected ()",
    ),
    (
        "image-as-floats",
        "cnn_categorical",
        "application/json",
        j({"observation": np.full((4, 84, 84), 0.5).tolist()}),
        422,
        "integers",
    ),
    # --- strategy, params, members
    (
        "unknown-strategy",
        "squashed_gaussian",
        "application/json",
        j({"observation": OK3, "strategy": "best"}),
        422,
        "'average'",
    ),
    (
        "discrete-strategy-on-box",
        "squashed_gaussian",
        "application/json",
        j({"observation": OK3, "strategy": "majority_vote"}),
        422,
        "choose from ['average'",
    ),
    (
        "box-strategy-on-discrete",
        "categorical",
        "application/json",
        j({"observation": [0, 0, 0, 0], "strategy": "density"}),
        422,
        "['majority_vote', 'soft_vote']",
    ),
    (
        "strategy-not-string",
        "squashed_gaussian",
        "application/json",
        j({"observation": OK3, "strategy": 5}),
        422,
        "strategy",
    ),
    (
        "unknown-param",
        "squashed_gaussian",
        "application/json",
        j({"observation": OK3, "strategy": "binning", "params": {"bin": 3}}),
        422,
        "accepts {'bins': 5}",
    ),
    (
        "param-for-paramless",
        "squashed_gaussian",
        "application/json",
        j({"observation": OK3, "params": {"h": 1}}),
        422,
        "no params",
    ),
    (
        "bins-zero",
        "squashed_gaussian",
        "application/json",
        j({"observation": OK3, "strategy": "binning", "params": {"bins": 0}}),
        422,
        "bins must be an int >= 1",
    ),
    (
        "bins-float",
        "squashed_gaussian",
        "application/json",
        j({"observation": OK3, "strategy": "binning", "params": {"bins": 2.5}}),
        422,
        "bins must be an int",
    ),
    (
        "h-negative",
        "squashed_gaussian",
        "application/json",
        j({"observation": OK3, "strategy": "density", "params": {"h": -1}}),
        422,
        "h must be",
    ),
    (
        "h-string",
        "squashed_gaussian",
        "application/json",
        j({"observation": OK3, "strategy": "density", "params": {"h": "x"}}),
        422,
        "h must be",
    ),
    (
        "params-not-object",
        "squashed_gaussian",
        "application/json",
        j({"observation": OK3, "params": [1]}),
        422,
        "params",
    ),
    (
        "unknown-member",
        "squashed_gaussian",
        "application/json",
        j({"observation": OK3, "members": [0, 9]}),
        422,
        "loaded members [2, 3, 4]",
    ),
    (
        "empty-members",
        "squashed_gaussian",
        "application/json",
        j({"observation": OK3, "members": []}),
        422,
        "must not be empty",
    ),
    (
        "repeated-members",
        "squashed_gaussian",
        "application/json",
        j({"observation": OK3, "members": [2, 2]}),
        422,
        "must not repeat",
    ),
    (
        "members-not-list",
        "squashed_gaussian",
        "application/json",
        j({"observation": OK3, "members": 2}),
        422,
        "members",
    ),
    (
        "members-strings",
        "squashed_gaussian",
        "application/json",
        j({"observation": OK3, "members": ["2"]}),
        422,
        "members.0",
    ),
    (
        "members-floats",
        "squashed_gaussian",
        "application/json",
        j({"observation": OK3, "members": [2.5]}),  # 2.0 is the member 2
        422,
        "members.0",
    ),
    # --- flags
    (
        "deterministic-string",
        "squashed_gaussian",
        "application/json",
        j({"observation": OK3, "deterministic": "yes"}),
        422,
        "deterministic",
    ),
    (
        "deterministic-int",
        "squashed_gaussian",
        "application/json",
        j({"observation": OK3, "deterministic": 0}),
        422,
        "deterministic",
    ),
    (
        "seed-negative",
        "squashed_gaussian",
        "application/json",
        j({"observation": OK3, "seed": -1}),
        422,
        "seed",
    ),
    (
        "seed-huge",
        "squashed_gaussian",
        "application/json",
        j({"observation": OK3, "seed": 2**70}),
        422,
        "seed",
    ),
    (
        "seed-float",
        "squashed_gaussian",
        "application/json",
        j({"observation": OK3, "seed": 1.5}),
        422,
        "seed",
    ),
    (
        "seed-string",
        "squashed_gaussian",
        "application/json",
        j({"observation": OK3, "seed": "1"}),
        422,
        "seed",
    ),
    (
        "return-members-string",
        "squashed_gaussian",
        "application/json",
        j({"observation": OK3, "return_members": "true"}),
        422,
        "return_members",
    ),
    (
        "unknown-field",
        "squashed_gaussian",
        "application/json",
        j({"observation": OK3, "obs": OK3}),
        422,
        "unknown field 'obs'",
    ),
    # --- what the OpenAPI schema says an observation is: numbers, within the server's limit
    (
        "bool-in-observation",
        "squashed_gaussian",
        "application/json",
        j({"observation": [False, 0.0, 0.0]}),
        422,
        "must hold numbers of dtype float32 (shape (3,)); got true/false",
    ),
    (
        "bool-in-batch",
        "squashed_gaussian",
        MP,
        mp({"observations": [OK3, [0.1, True, 0.3]]}),
        422,
        "got true/false",
    ),
    ("bool-discrete", "qvalues", "application/json", j({"observation": True}), 422, "true/false"),
    (
        "beyond-max-observation-abs",
        "squashed_gaussian",
        "application/json",
        j({"observation": [0.1, 1e13, 0.3]}),
        422,
        "observation values must lie in [-1e+12, 1e+12]",
    ),
    (
        "big-json-integer",
        "squashed_gaussian",
        "application/json",
        b'{"observation": [0.1, 100000000000000000000000000000000000000000, 0.3]}',
        422,
        "observation",
    ),
    (
        "h-beyond-float",
        "squashed_gaussian",
        "application/json",
        b'{"observation": [0.1, 0.2, 0.3], "strategy": "density", "params": {"h": 1'
        + b"0" * 400
        + b"}}",
        422,
        "h must be a finite float > 0",
    ),
    (
        "seed-fractional",
        "squashed_gaussian",
        "application/json",
        j({"observation": OK3, "seed": 1.5}),
        422,
        "seed",
    ),
]


@pytest.mark.filterwarnings("ignore:overflow encountered in cast:RuntimeWarning")
@pytest.mark.parametrize(
    ("case", "content_type", "body", "status", "message"),
    [pytest.param(*row[1:], id=row[0]) for row in BAD],
)
def test_bad_input_is_a_helpful_4xx(clients, case, content_type, body, status, message):
    r = clients[case].post("/act", content=body, headers={"content-type": content_type})
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/json")
    error = r.json()
    assert error["status"] == status
    assert message in error["detail"], error["detail"]
    assert "Traceback" not in error["detail"]


@pytest.mark.parametrize(
    ("method", "path", "status"),
    [
        ("GET", "/act", 405),
        ("PUT", "/act", 405),
        ("POST", "/info", 405),
        ("GET", "/nope", 404),
        ("POST", "/admin/reload", 404),  # no token configured: admin routes are off
    ],
)
def test_wrong_routes_are_json_4xx(clients, method, path, status):
    r = clients["squashed_gaussian"].request(method, path)
    assert r.status_code == status
    assert r.json()["status"] == status


@pytest.mark.parametrize(
    ("whole", "integral"),
    [
        ({"seed": 7.0}, {"seed": 7}),
        ({"members": [3.0, 2.0]}, {"members": [3, 2]}),
        (
            {"strategy": "binning", "params": {"bins": 3.0}},
            {"strategy": "binning", "params": {"bins": 3}},
        ),
    ],
)
def test_whole_floats_are_the_integers_json_schema_says_they_are(clients, whole, integral):
    # JSON has one number type: a client's serializer may write 7 as 7.0, and the OpenAPI
    # schema's "integer" accepts both, so the server must too (and answer the same).
    client = clients["squashed_gaussian"]
    base = {"observations": [OK3, [0.3, -0.2, 0.1]], "deterministic": False}
    as_float = client.post("/act", json={**base, "seed": 1, **whole})
    as_int = client.post("/act", json={**base, "seed": 1, **integral})
    assert as_float.status_code == 200, as_float.text
    assert as_float.json() == as_int.json()


def test_a_valid_request_still_works_after_the_bad_ones(clients):
    r = clients["squashed_gaussian"].post("/act", json={"observation": OK3})
    assert r.status_code == 200
