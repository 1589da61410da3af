"""Bad input, sized by the caller: schemathesis over a live server's OpenAPI schema, hypothesis
over the msgpack decoder, and malformed WebSocket frames written byte by byte.

Every function returns the count of cases tried per kind and the list of server errors seen (a
5xx, a crash, an exception other than the codec's own); the tests assert that list is empty.
"""

from __future__ import annotations

import base64
import contextlib
import json
import os
import random
import socket
import struct
import time
from collections import Counter

import hypothesis
import msgpack
import numpy as np
import schemathesis
from hypothesis import HealthCheck, Phase
from hypothesis import strategies as st
from schemathesis.generation import GenerationMode

import tests.schemathesis_msgpack  # noqa: F401  registers the msgpack serializer
from seerl.wire import MSGPACK, CodecError, decode_object
from tests.server.conftest import pack_array

# --- schemathesis --------------------------------------------------------------------------------


# the msgpack serializer: tests.schemathesis_msgpack (imported above)


def schemathesis_run(url: str, token: str, *, max_examples: int) -> tuple[dict, list[str]]:
    """Every operation of the live server's schema, positive and negative inputs, fixed seed."""
    schema = schemathesis.openapi.from_url(f"{url}/openapi.json")
    statuses: Counter[str] = Counter()
    errors: list[str] = []

    def fuzz(strategy, headers: dict[str, str] | None) -> None:
        @hypothesis.settings(
            max_examples=max_examples,
            deadline=None,
            database=None,
            derandomize=True,
            phases=[Phase.explicit, Phase.generate],
            suppress_health_check=list(HealthCheck),
        )
        @hypothesis.given(case=strategy)
        def call(case) -> None:
            response = case.call(headers=headers, timeout=30)
            statuses[f"{response.status_code // 100}xx"] += 1
            if response.status_code >= 500:
                errors.append(
                    f"{case.method} {case.path} -> {response.status_code}: {response.text[:200]}"
                )

        # Unsatisfiable: e.g. no negative input exists for a route without parameters.
        with contextlib.suppress(hypothesis.errors.Unsatisfiable):
            call()

    for result in schema.get_all_operations():
        operation = result.ok()
        headers = {"authorization": f"Bearer {token}"} if "/admin" in operation.path else None
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
            fuzz(operation.as_strategy(generation_mode=mode), headers)
    tried = sum(statuses.values())
    figures = {"cases": tried, **dict(sorted(statuses.items()))}
    return figures, errors


# --- msgpack decoder -----------------------------------------------------------------------------

DTYPES = ["uint8", "int64", "<f4", ">f8", "float16", "bool", "object", "U8", "c8", "V4", "M8",
          "float128", "O", "xyz", "", "i9", "<U2"]  # fmt: skip

scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**63), max_value=2**64 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20),
    st.binary(max_size=64),
)
structures = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=6),
        st.dictionaries(st.one_of(st.text(max_size=12), st.sampled_from(["__ndarray__"])), inner,
                        max_size=6),
    ),
    max_leaves=30,
)  # fmt: skip
shapes = st.one_of(
    st.lists(st.integers(min_value=-3, max_value=2**40), max_size=20),
    st.lists(st.sampled_from([0, 1, 2, 3, 4, True, 1.5, "3", None, [2]]), max_size=4),
    scalars,
)
ndarray_maps = st.fixed_dictionaries(
    {"__ndarray__": st.sampled_from([True, 1, "yes"])},
    optional={
        "dtype": st.one_of(st.sampled_from(DTYPES), scalars),
        "shape": shapes,
        "data": st.one_of(st.binary(max_size=128), scalars),
    },
)
act_bodies = st.fixed_dictionaries(
    {},
    optional={
        "observation": st.one_of(ndarray_maps, structures),
        "observations": st.one_of(ndarray_maps, structures),
        "strategy": st.one_of(st.sampled_from(["average", "majority_vote", "nope"]), scalars),
        "members": st.one_of(st.lists(st.integers(-2, 10), max_size=6), scalars),
        "params": st.one_of(structures, st.dictionaries(st.sampled_from(["bins", "h"]), scalars)),
        "seed": scalars,
        "return_members": scalars,
        "deterministic": scalars,
    },
)


def _decodes_cleanly(body: bytes) -> str | None:
    """decode() either returns a dict or raises CodecError; anything else is a bug."""
    try:
        payload = decode_object(body, MSGPACK)
    except CodecError as exc:
        return None if 400 <= exc.status < 500 else f"CodecError status {exc.status}"
    except Exception as exc:  # the finding this fuzz exists for
        return f"{type(exc).__name__}: {exc}"[:300]
    return None if isinstance(payload, dict) else f"decoded to {type(payload).__name__}"


def msgpack_fuzz(client, *, examples: int) -> tuple[dict, list[str]]:
    """The decoder alone over random bytes, random structures and hostile __ndarray__ maps; then
    whole /act requests (in-process app) built from them: 4xx or 200, never 5xx."""
    counts: Counter[str] = Counter()
    errors: list[str] = []
    settings = hypothesis.settings(
        max_examples=examples,
        deadline=None,
        database=None,
        derandomize=True,
        phases=[Phase.generate],
        suppress_health_check=list(HealthCheck),
    )

    def decoder_case(kind: str, body: bytes) -> None:
        counts[kind] += 1
        if why := _decodes_cleanly(body):
            errors.append(f"{kind}: {why} on {body[:80]!r}")

    @settings
    @hypothesis.given(st.binary(max_size=512))
    def random_bytes(body: bytes) -> None:
        decoder_case("random bytes", body)

    @settings
    @hypothesis.given(structures)
    def random_structures(value) -> None:
        decoder_case("random msgpack structures", msgpack.packb(value, use_bin_type=True))

    @settings
    @hypothesis.given(ndarray_maps)
    def hostile_ndarrays(value) -> None:
        decoder_case("__ndarray__ maps (dtype/shape/data)", msgpack.packb(value, use_bin_type=True))
        decoder_case(
            "__ndarray__ maps (dtype/shape/data)",
            msgpack.packb({"observation": value}, use_bin_type=True),
        )

    @settings
    @hypothesis.given(act_bodies)
    def act_requests(value) -> None:
        counts["/act msgpack requests"] += 1
        body = msgpack.packb(value, use_bin_type=True)
        r = client.post("/act", content=body, headers={"content-type": MSGPACK})
        if r.status_code >= 500:
            errors.append(f"/act -> {r.status_code} for {value!r:.200}")

    for run in (random_bytes, random_structures, hostile_ndarrays, act_requests):
        run()
    # Arrays whose data length lies about their shape, by one byte either way, at every dtype.
    rng = np.random.default_rng(0)
    for dtype in ("uint8", "int16", "int64", "float32", "float64", "bool"):
        arr = rng.normal(size=(2, 3)).astype(dtype)
        packed = pack_array(arr)
        for delta in (-1, 1, -arr.itemsize, arr.itemsize):
            data = packed["data"] + b"\0" * delta if delta > 0 else packed["data"][:delta]
            decoder_case("wrong data lengths", msgpack.packb({**packed, "data": data}))
    return dict(counts), errors


# --- WebSocket frames ----------------------------------------------------------------------------


def _handshake(
    port: int, path: str = "/act/ws", version: str = "13"
) -> tuple[socket.socket, int, bytes]:
    """Open a WebSocket by hand: (socket, HTTP status of the handshake, bytes read past it)."""
    sock = socket.create_connection(("127.0.0.1", port), timeout=5)
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall(
        (
            f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
            f"Sec-WebSocket-Version: {version}\r\n\r\n"
        ).encode()
    )
    head = b""
    while b"\r\n\r\n" not in head:
        chunk = sock.recv(4096)
        if not chunk:
            break
        head += chunk
    status = int(head[9:12]) if head[:4] == b"HTTP" else 0
    return sock, status, head.split(b"\r\n\r\n", 1)[1] if b"\r\n\r\n" in head else b""


def frame(
    opcode: int,
    payload: bytes,
    *,
    fin: bool = True,
    rsv: int = 0,
    mask: bool = True,
    declared: int | None = None,
) -> bytes:
    """One WebSocket frame, with every field under the caller's control."""
    n = len(payload) if declared is None else declared
    out = bytes([(0x80 if fin else 0) | (rsv << 4) | opcode])
    m = 0x80 if mask else 0
    if n < 126:
        out += bytes([m | n])
    elif n < 1 << 16:
        out += bytes([m | 126]) + struct.pack(">H", n)
    else:
        out += bytes([m | 127]) + struct.pack(">Q", n)
    if mask:
        key = os.urandom(4)
        out += key + bytes(b ^ key[i % 4] for i, b in enumerate(payload))
    else:
        out += payload
    return out


def _read_frames(
    sock: socket.socket, data: bytes, timeout: float
) -> tuple[list[tuple[int, bytes]], bool]:
    """Server frames until it closes or ``timeout`` passes: ([(opcode, payload)], closed)."""
    sock.settimeout(0.2)
    deadline = time.monotonic() + timeout
    closed = False
    while time.monotonic() < deadline:
        try:
            chunk = sock.recv(65536)
        except TimeoutError:
            if data:
                break
            continue
        except OSError:
            closed = True
            break
        if not chunk:
            closed = True
            break
        data += chunk
    frames = []
    while len(data) >= 2:
        opcode, n = data[0] & 0x0F, data[1] & 0x7F
        offset = 2
        if n == 126:
            n, offset = struct.unpack(">H", data[2:4])[0], 4
        elif n == 127:
            n, offset = struct.unpack(">Q", data[2:10])[0], 10
        if len(data) < offset + n:
            break
        frames.append((opcode, data[offset : offset + n]))
        data = data[offset + n :]
    return frames, closed


def _reply_status(opcode: int, payload: bytes) -> int | None:
    """The ``status`` of an error reply (text: JSON, binary: msgpack), None for an answer."""
    try:
        body = json.loads(payload) if opcode == 1 else msgpack.unpackb(payload, raw=False)
    except Exception:  # a reply we cannot read is reported by the caller as such
        return -1
    return body.get("status") if isinstance(body, dict) else -1


def ws_cases(max_body_bytes: int, random_cases: int, seed: int = 0) -> dict[str, list[bytes]]:
    """name -> the bytes to send after the handshake (then the socket is closed)."""
    valid = json.dumps({"observation": [0.1, 0.2, 0.3]}).encode()
    cases = {
        "text that is not JSON": [frame(1, b"{oops")],
        "JSON that is not an object": [frame(1, b"[1, 2, 3]")],
        "JSON nested 100k deep": [frame(1, b"[" * 100_000 + b"]" * 100_000)],
        "invalid UTF-8 in a text frame": [frame(1, b"\xff\xfe{}")],
        "binary garbage": [frame(2, os.urandom(256))],
        "msgpack of the wrong shape": [frame(2, msgpack.packb({"observation": [[1, 2]] * 3}))],
        "msgpack ndarray with a lying length": [
            frame(
                2, msgpack.packb({"observation": {**pack_array(np.zeros(3, "f4")), "data": b"x"}})
            )
        ],
        "empty text frame": [frame(1, b"")],
        "empty binary frame": [frame(2, b"")],
        "message just over the body limit": [frame(2, b"\0" * (max_body_bytes + 10))],
        "frame over the WebSocket size limit": [frame(2, b"\0" * (max_body_bytes + 128 * 1024))],
        "declared length 2^63 - 1, then hang up": [frame(2, b"abc", declared=2**63 - 1)],
        "unmasked client frame": [frame(1, valid, mask=False)],
        "reserved bits set": [frame(1, valid, rsv=0b111)],
        "unknown opcode 0x3": [frame(3, valid)],
        "unknown control opcode 0xB": [frame(0xB, b"")],
        "control frame over 125 bytes": [frame(9, b"p" * 200)],
        "fragmented control frame": [frame(9, b"ping", fin=False)],
        "continuation without a start": [frame(0, valid)],
        "close mid-message (first fragment, then close)": [
            frame(1, valid[:10], fin=False),
            frame(8, struct.pack(">H", 1000)),
        ],
        "hang up mid-message (first fragment only)": [frame(2, b"\x81\xab", fin=False)],
        "hang up mid-frame (half a header)": [frame(1, valid)[:3]],
        "close with an invalid code": [frame(8, struct.pack(">H", 999))],
        "close with a 1-byte payload": [frame(8, b"\x03")],
        "data after close": [frame(8, struct.pack(">H", 1000)), frame(1, valid)],
        "ping flood (200 pings)": [frame(9, b"x") for _ in range(200)],
        "valid message then garbage": [frame(1, valid), os.urandom(64)],
    }
    rng = random.Random(seed)
    for k in range(random_cases):
        if k % 2:
            cases[f"random bytes #{k}"] = [rng.randbytes(rng.randint(1, 300))]
        else:
            opcode = rng.choice([0, 1, 2, 8, 9, 10, rng.randint(0, 15)])
            payload = rng.randbytes(rng.randint(0, 200))
            cases[f"random frame #{k}"] = [
                frame(
                    opcode,
                    payload,
                    fin=rng.random() < 0.8,
                    rsv=rng.choice([0, 0, 0, rng.randint(0, 7)]),
                    mask=rng.random() < 0.9,
                )
            ]
    return cases


def ws_fuzz(port: int, *, max_body_bytes: int, random_cases: int) -> tuple[dict, list[str]]:
    """Send every malformed case on a fresh connection; the server must answer in-protocol (an
    error reply with a 4xx status, or a close) and go on serving a valid exchange afterwards."""
    errors: list[str] = []
    outcomes: Counter[str] = Counter()
    cases = ws_cases(max_body_bytes, random_cases)
    for name, chunks in cases.items():
        sock, status, leftover = _handshake(port)
        try:
            if status != 101:
                errors.append(f"{name}: handshake answered {status}")
                continue
            try:
                for chunk in chunks:
                    sock.sendall(chunk)
            except OSError:
                pass  # the server may close before we are done: that is a refusal
            frames, closed = _read_frames(sock, leftover, timeout=1.0)
        finally:
            sock.close()
        statuses = [_reply_status(op, p) for op, p in frames if op in (1, 2)]
        for status in statuses:
            if status is not None and not (400 <= status < 500):
                errors.append(f"{name}: reply status {status}")
        if any(op == 8 for op, _ in frames) or closed:
            outcomes["closed by the server"] += 1
        elif statuses:
            outcomes["error reply, connection kept"] += 1
        else:
            outcomes["ignored, connection kept"] += 1
    for version in ("8", "banana"):  # a handshake the server must refuse, not crash on
        sock, status, _ = _handshake(port, version=version)
        outcomes["bad handshakes refused"] += status != 101
        sock.close()
    # Afterwards a normal exchange still works.
    sock, _, leftover = _handshake(port)
    sock.sendall(frame(1, json.dumps({"observation": [0.1, 0.2, 0.3]}).encode()))
    frames, _ = _read_frames(sock, leftover, timeout=5.0)
    sock.close()
    if not frames or _reply_status(*frames[0]) is not None:
        errors.append(f"valid message after the fuzz: {frames[:1]!r}")
    return {"cases": len(cases) + 2, **dict(outcomes)}, errors
