"""Integration: a real ``seerl serve`` (uvicorn) on 127.0.0.1, over real sockets."""

from __future__ import annotations

import json
import signal
import time
from concurrent.futures import ThreadPoolExecutor

import httpx
import msgpack
import numpy as np
import pytest
from websockets.sync.client import connect

from seerl.arrays import array_from_map
from tests.server.conftest import CASES, TOKEN, LiveServer, core_answer, observations, pack_array

AUTH = {"authorization": f"Bearer {TOKEN}"}


def _hook(obj):
    return array_from_map(obj) if obj.get("__ndarray__") is True else obj


def _reload(live: LiveServer, bundle) -> str:
    r = httpx.post(
        f"{live.url}/admin/reload", json={"bundle": str(bundle)}, headers=AUTH, timeout=30
    )
    assert r.status_code == 200, r.text
    return r.json()["bundle"]


def test_probes(live):
    assert httpx.get(f"{live.url}/healthz").json() == {"status": "ok", "bundle": None}
    ready = httpx.get(f"{live.url}/readyz")
    assert ready.status_code == 200 and ready.json()["status"] == "ready"
    assert "seerl_bundle_info" in httpx.get(f"{live.url}/metrics").text


@pytest.mark.parametrize("case", CASES)
def test_act_for_every_head_type(live, bundles, case):
    bundle_id = _reload(live, bundles[case])
    info = httpx.get(f"{live.url}/info").json()
    assert info["bundle"] == bundle_id
    obs = observations(case, 4, seed=21)
    with httpx.Client(base_url=live.url, timeout=30) as client:
        for strategy in [s["name"] for s in info["strategies"]]:
            expected, _ = core_answer(bundles[case], obs, strategy, seed=5)
            r = client.post(
                "/act", json={"observations": obs.tolist(), "strategy": strategy, "seed": 5}
            )
            assert r.status_code == 200, r.text
            assert r.json()["bundle"] == bundle_id
            np.testing.assert_allclose(
                np.asarray(r.json()["actions"]), expected, rtol=1e-5, atol=1e-6
            )
            single, _ = core_answer(bundles[case], obs[:1], strategy, seed=5)
            one = client.post(
                "/act", json={"observation": obs[0].tolist(), "strategy": strategy, "seed": 5}
            )
            np.testing.assert_allclose(
                np.asarray(one.json()["action"]), single[0], rtol=1e-5, atol=1e-6
            )
        r = client.post(
            "/act",
            content=msgpack.packb({"observations": pack_array(obs), "return_members": True}),
            headers={"content-type": "application/msgpack"},
        )
        assert r.headers["content-type"] == "application/msgpack"
        body = msgpack.unpackb(r.content, object_hook=_hook)
        assert body["member_actions"].shape[:2] == (len(info["members"]), 4)


def test_websocket_episode(live, bundles):
    _reload(live, bundles["squashed_gaussian"])
    obs = observations("squashed_gaussian", 300, seed=22)
    expected, _ = core_answer(bundles["squashed_gaussian"], obs, "average")
    ws_url = live.url.replace("http://", "ws://") + "/act/ws"
    with connect(ws_url) as ws:
        for t in range(300):
            ws.send(json.dumps({"observation": obs[t].tolist()}))
            reply = json.loads(ws.recv(timeout=10))
            np.testing.assert_allclose(reply["action"], expected[t], rtol=1e-5, atol=1e-6)
        ws.send(msgpack.packb({"observation": pack_array(obs[0])}))
        reply = msgpack.unpackb(ws.recv(timeout=10), object_hook=_hook)
        np.testing.assert_allclose(reply["action"], expected[0], rtol=1e-5, atol=1e-6)
        ws.send("{oops")
        assert json.loads(ws.recv(timeout=10))["status"] == 400


def test_reload_over_the_wire(live, bundles, tmp_path):
    import shutil

    first = _reload(live, bundles["squashed_gaussian"])
    second = _reload(live, bundles["other"])
    assert first != second
    assert httpx.post(f"{live.url}/act", json={"observation": [0, 0, 0]}).json()["bundle"] == second
    bad = tmp_path / "bad"
    shutil.copytree(bundles["squashed_gaussian"], bad)
    (bad / "policies" / "member-2.safetensors").write_bytes(b"garbage")
    r = httpx.post(f"{live.url}/admin/reload", json={"bundle": str(bad)}, headers=AUTH)
    assert r.status_code == 422 and "sha256 mismatch" in r.json()["detail"]
    assert httpx.post(f"{live.url}/act", json={"observation": [0, 0, 0]}).json()["bundle"] == second
    assert httpx.post(f"{live.url}/admin/reload", json={"bundle": str(bad)}).status_code == 401
    assert (
        httpx.post(
            f"{live.url}/admin/reload",
            json={"bundle": str(bad)},
            headers={"authorization": "Bearer no"},
        ).status_code
        == 403
    )


def test_body_limit_over_the_wire(live, bundles):
    _reload(live, bundles["squashed_gaussian"])
    big = b'{"observations": [' + b"[0.1, 0.2, 0.3]," * 300_000 + b"[0, 0, 0]]}"  # ~5 MB
    r = httpx.post(
        f"{live.url}/act", content=big, headers={"content-type": "application/json"}, timeout=30
    )
    assert r.status_code == 413

    def chunks():
        for i in range(0, len(big), 65536):
            yield big[i : i + 65536]

    r = httpx.post(
        f"{live.url}/act",
        content=chunks(),
        headers={"content-type": "application/json"},
        timeout=30,
    )
    assert r.status_code == 413
    assert httpx.get(f"{live.url}/healthz").status_code == 200


def test_concurrency_limit_and_sigterm_drain_on_a_real_server(bundles):
    server = LiveServer(bundles["cnn_categorical"], "--max-concurrency", "1", "--batching", "off")
    try:
        obs = observations("cnn_categorical", 48, seed=23)
        body = msgpack.packb({"observations": pack_array(obs)})
        headers = {"content-type": "application/msgpack"}

        def post(_):
            return httpx.post(f"{server.url}/act", content=body, headers=headers, timeout=60)

        with ThreadPoolExecutor(8) as pool:
            responses = list(pool.map(post, range(16)))
        codes = [r.status_code for r in responses]
        assert set(codes) <= {200, 503} and 200 in codes and 503 in codes, codes
        busy = next(r for r in responses if r.status_code == 503)
        assert busy.headers["retry-after"] == "1"
        # SIGTERM while a request is in flight: it is answered before the process exits
        with ThreadPoolExecutor(1) as pool:
            pending = pool.submit(post, 0)
            deadline = time.monotonic() + 10
            while "seerl_in_flight_requests 1.0" not in httpx.get(f"{server.url}/metrics").text:
                assert time.monotonic() < deadline
            server.proc.send_signal(signal.SIGTERM)
            assert pending.result(timeout=60).status_code == 200
    finally:
        # uvicorn re-raises the signal after its graceful shutdown
        assert server.stop() in (0, -signal.SIGTERM)
