"""POST /act and WS /act/ws give one answer (one /act path).

Good and bad requests, each limit included: the body size, the batch size and the API key. Each
HTTP request gets the status it should; a WebSocket message gets the same status and payload
(errors as its {detail, status} message in the frame's codec), with the transport's own wording
for the body limit and, for a wrong API key, the handshake refused (close code 1008).
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator

import msgpack
import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from seerl.wire import JSON, MSGPACK
from server.app import create_app
from server.settings import ServerSettings
from tests.server.conftest import observations, pack_array

KEY = "act-paths-key"
LIMITS = {"max_body_bytes": 2048, "max_batch": 4, "api_key": KEY}


@contextlib.contextmanager
def _client(bundle) -> Iterator[TestClient]:
    app = create_app(ServerSettings(bundle=str(bundle), **LIMITS))
    with TestClient(app, raise_server_exceptions=False) as client:
        yield client


def _requests() -> list[tuple[str, bytes, str]]:
    obs = observations("squashed_gaussian", 200, seed=5)
    as_json = [
        ("one observation", {"observation": obs[0].tolist()}),
        ("a batch", {"observations": obs[:3].tolist(), "strategy": "density", "seed": 2}),
        ("members", {"observation": obs[1].tolist(), "return_members": True}),
        ("wrong shape", {"observation": [1, 2]}),
        ("unknown strategy", {"observation": obs[0].tolist(), "strategy": "soft_vote"}),
        ("too many observations", {"observations": obs[:5].tolist()}),
        ("oversize body", {"observations": obs.tolist()}),
        ("not an object", [1]),
    ]
    cases = [(name, json.dumps(p).encode(), JSON) for name, p in as_json]
    one = msgpack.packb({"observation": pack_array(obs[2])}, use_bin_type=True)
    cases += [
        ("msgpack", one, MSGPACK),
        ("malformed json", b"not json", JSON),
        ("malformed msgpack", b"\xc1", MSGPACK),
        ("empty", b"", JSON),
    ]
    return cases


def _http(client: TestClient, body: bytes, codec: str, key: str = KEY) -> tuple[int, bytes]:
    r = client.post("/act", content=body, headers={"content-type": codec, "x-api-key": key})
    return r.status_code, r.content


@pytest.fixture(scope="module")
def answers(bundles):
    """(HTTP, WebSocket) answers per request name."""
    bundle = bundles["squashed_gaussian"]
    cases = _requests()
    out: dict[str, dict[str, object]] = {name: {} for name, _, _ in cases}
    out["bad key"] = {}
    with _client(bundle) as client:
        for name, body, codec in cases:
            out[name]["http"] = _http(client, body, codec)
        out["bad key"]["http"] = _http(client, b"{}", JSON, "wrong")
        with client.websocket_connect("/act/ws", headers={"x-api-key": KEY}) as ws:
            for name, body, codec in cases:
                if codec == MSGPACK:
                    ws.send_bytes(body)
                    out[name]["ws"] = ws.receive_bytes()
                else:
                    ws.send_text(body.decode())
                    out[name]["ws"] = ws.receive_text().encode()
        wrong = {"x-api-key": "wrong"}
        with (
            pytest.raises(WebSocketDisconnect) as refused,
            client.websocket_connect("/act/ws", headers=wrong) as ws,
        ):
            ws.receive_text()
        out["bad key"]["ws"] = refused.value.code
    return out


EXPECTED_STATUS = {
    "one observation": 200,
    "a batch": 200,
    "members": 200,
    "wrong shape": 422,
    "unknown strategy": 422,
    "too many observations": 422,
    "oversize body": 413,
    "not an object": 400,
    "msgpack": 200,
    "malformed json": 400,
    "malformed msgpack": 400,
    "empty": 400,
    "bad key": 401,
}


@pytest.mark.parametrize("name", sorted(EXPECTED_STATUS))
def test_each_request_gets_its_status_and_a_json_error_body(answers, name):
    status, body = answers[name]["http"]
    assert status == EXPECTED_STATUS[name]
    if status != 200:
        assert json.loads(body)["status"] == status


@pytest.mark.parametrize("name", sorted(set(EXPECTED_STATUS) - {"bad key"}))
def test_a_websocket_message_gets_the_same_answer(answers, name):
    status, http_body = answers[name]["http"]
    ws_body = answers[name]["ws"]
    if status == 200:  # the same payload, encoded by the same codec
        assert ws_body == http_body
        return
    codec = MSGPACK if name.endswith("msgpack") else JSON
    reply = msgpack.unpackb(ws_body) if codec == MSGPACK else json.loads(ws_body)
    expected = json.loads(http_body)  # HTTP errors are always JSON
    assert reply["status"] == expected["status"] == status
    if name == "oversize body":  # each transport words the body limit its own way
        assert "limit of 2048 bytes" in reply["detail"] and "limit of 2048" in expected["detail"]
    else:
        assert reply == expected
    if name == "too many observations":
        assert "exceeds this server's limit of 4" in reply["detail"]


def test_a_wrong_api_key_is_refused_on_every_entry_point(answers):
    assert answers["bad key"]["http"][0] == 401
    assert b"X-API-Key" in answers["bad key"]["http"][1]
    assert answers["bad key"]["ws"] == 1008  # the WebSocket refuses at the handshake


def test_the_concurrency_limit_holds_on_every_entry_point(bundles):
    """With max_concurrency pieces of /act work in flight, HTTP and WebSocket both answer 503."""
    body = json.dumps({"observation": observations("squashed_gaussian", 1)[0].tolist()})
    with _client(bundles["squashed_gaussian"]) as client:
        in_flight = client.app.state.seerl.in_flight
        limit = client.app.state.seerl.settings.max_concurrency
        with client.websocket_connect("/act/ws", headers={"x-api-key": KEY}) as ws:
            in_flight.act += limit  # as if that many requests were being answered
            try:
                status, http_body = _http(client, body.encode(), JSON)
                ws.send_text(body)
                reply = json.loads(ws.receive_text())
            finally:
                in_flight.act -= limit
            assert status == reply["status"] == 503
            assert "server busy" in json.loads(http_body)["detail"]
            assert reply["detail"] == "server busy: too many requests in flight; retry"
            ws.send_text(body)  # admitted again once there is room
            assert "action" in json.loads(ws.receive_text())
        assert in_flight.act == 0
