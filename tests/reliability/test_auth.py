"""Admin routes, API key, CORS and the listening address."""

from __future__ import annotations

import ast
import hmac
import os
from pathlib import Path
from unittest import mock

import httpx
import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from server.app import create_app
from server.settings import ServerSettings
from tests.reliability.harness import REPO, ServeProcess, listening_addresses
from tests.reliability.scenarios import AUTH, TOKEN

OBS = {"observation": [0.1, 0.2, 0.3]}


@pytest.fixture
def in_process(pair):
    def make(**settings) -> TestClient:
        return TestClient(create_app(ServerSettings(bundle=pair[0], **settings)))

    return make


@pytest.mark.parametrize("token", [None, ""])
def test_admin_routes_are_off_without_a_token(in_process, pair, token):
    with in_process(token=token) as client:
        r = client.post("/admin/reload", json={"bundle": str(pair[1])}, headers=AUTH)
        assert r.status_code == 404
        assert "/admin/reload" not in client.get("/openapi.json").json()["paths"]


def test_admin_refuses_a_missing_or_wrong_token(server, pair):
    url, body = f"{server.url}/admin/reload", {"bundle": str(pair[1])}
    before = httpx.get(f"{server.url}/readyz").json()["bundle"]
    for headers, status in [
        ({}, 401),
        ({"authorization": TOKEN}, 401),
        ({"authorization": f"Basic {TOKEN}"}, 401),
        ({"authorization": "Bearer"}, 401),
        ({"authorization": "Bearer wrong"}, 403),
        ({"authorization": f"Bearer {TOKEN[:-1]}"}, 403),
        ({"authorization": f"Bearer {TOKEN}x"}, 403),
    ]:
        assert httpx.post(url, json=body, headers=headers).status_code == status, headers
    assert httpx.get(f"{server.url}/readyz").json()["bundle"] == before


def test_secrets_are_compared_in_constant_time(in_process, monkeypatch):
    calls = []
    real = hmac.compare_digest

    def spy(a, b):
        calls.append((a, b))
        return real(a, b)

    monkeypatch.setattr(hmac, "compare_digest", spy)
    with in_process(token="t0ken", api_key="k3y") as client:
        assert (
            client.post("/admin/reload", json={}, headers={"authorization": "Bearer x"}).status_code
            == 403
        )
        assert client.post("/act", json=OBS, headers={"x-api-key": "nope"}).status_code == 401
    assert (b"x", b"t0ken") in calls and (b"nope", b"k3y") in calls
    # And no secret is ever compared with == / != anywhere in the server.
    for path in sorted((REPO / "server").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Compare) and any(
                isinstance(op, ast.Eq | ast.NotEq) for op in node.ops
            ):
                names = {
                    n.id if isinstance(n, ast.Name) else n.attr
                    for side in [node.left, *node.comparators]
                    for n in ast.walk(side)
                    if isinstance(n, ast.Name | ast.Attribute)
                }
                secret = [
                    n
                    for n in names
                    if any(s in n.lower() for s in ("token", "secret", "api_key", "password"))
                ]
                assert not secret, f"{path.name}:{node.lineno} compares {secret} with ==/!="


def test_api_key_is_off_by_default_and_enforced_when_set(in_process):
    with in_process() as client:
        assert client.post("/act", json=OBS).status_code == 200
    with in_process(api_key="k3y") as client:
        for headers, status in [({}, 401), ({"x-api-key": "k3"}, 401), ({"x-api-key": "k3y"}, 200)]:
            assert client.post("/act", json=OBS, headers=headers).status_code == status
            assert client.get("/info", headers=headers).status_code == status
        assert client.get("/healthz").status_code == 200
        with (
            pytest.raises(WebSocketDisconnect) as closed,
            client.websocket_connect("/act/ws") as ws,
        ):
            ws.receive_json()
        assert closed.value.code == 1008
        with client.websocket_connect("/act/ws", headers={"x-api-key": "k3y"}) as ws:
            ws.send_json(OBS)
            assert "action" in ws.receive_json()


def test_seerl_serve_api_key_flag_over_the_wire(pair, work):
    server = ServeProcess(pair[0], "--api-key", "wire-key", log_dir=work)
    try:
        assert httpx.post(f"{server.url}/act", json=OBS).status_code == 401
        ok = httpx.post(f"{server.url}/act", json=OBS, headers={"x-api-key": "wire-key"})
        assert ok.status_code == 200
    finally:
        server.stop()


def test_cors_is_off_by_default(server):
    origin = {"origin": "http://evil.example"}
    r = httpx.get(f"{server.url}/info", headers=origin)
    assert r.status_code == 200 and "access-control-allow-origin" not in r.headers
    preflight = httpx.options(
        f"{server.url}/act",
        headers={**origin, "access-control-request-method": "POST"},
    )
    assert "access-control-allow-origin" not in preflight.headers
    r = httpx.post(f"{server.url}/act", json=OBS, headers=origin)
    assert "access-control-allow-origin" not in r.headers


def test_binds_127_0_0_1_unless_asked(server):
    with mock.patch.dict(os.environ, clear=False) as env:
        env.pop("SEERL_HOST", None)
        assert ServerSettings().host == "127.0.0.1"
    # The server fixture was started without --host: its only listening socket is loopback.
    assert listening_addresses(server.port) == ["127.0.0.1"]
    assert Path("/proc/net/tcp").exists()
