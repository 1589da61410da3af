"""The server contract against ``seerl serve --ray --replicas 2`` (one server for the module)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import msgpack
import numpy as np
import pytest
from websockets.sync.client import connect

from seerl.arrays import array_from_map
from tests.factories import make_bundle
from tests.ray.conftest import RayServer, require_ray
from tests.server.conftest import core_answer, observations, pack_array, serve_in_process
from tests.server.test_bad_inputs import BAD

require_ray()

pytestmark = [pytest.mark.ray, pytest.mark.filterwarnings("ignore:.*starlette.testclient.*")]

CASE = "squashed_gaussian"


@pytest.fixture(scope="module")
def bundle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_bundle(tmp_path_factory.mktemp("ray-bundle") / CASE, CASE)


@pytest.fixture(scope="module")
def server(bundle, tmp_path_factory) -> Iterator[RayServer]:
    srv = RayServer(bundle, tmp_path_factory.mktemp("ray-serve"), replicas=2)
    try:
        yield srv
    finally:
        srv.stop()


@pytest.fixture(scope="module")
def http(server) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=server.url, timeout=30) as client:
        yield client


def _hook(obj):
    return array_from_map(obj) if obj.get("__ndarray__") is True else obj


def test_probes_and_metrics(http):
    assert http.get("/healthz").json() == {"status": "ok", "bundle": None}
    ready = http.get("/readyz")
    assert ready.status_code == 200 and ready.json()["status"] == "ready"
    metrics = http.get("/metrics")
    assert metrics.status_code == 200 and "seerl_bundle_info" in metrics.text


def test_the_page_and_its_stats_under_ray(http):
    """GET / (the page), its script and GET /stats: the same app's routes on every replica."""
    page = http.get("/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert page.text.count('<tr data-member="') == 5 and 'id="kl-heatmap"' not in page.text
    assert http.get("/page/assets/page.js").status_code == 200
    stats = http.get("/stats")
    assert (
        stats.status_code == 200 and stats.json()["bundle"] == http.get("/readyz").json()["bundle"]
    )


def test_info_is_the_single_process_info(http, bundle):
    with serve_in_process(bundle) as local:
        expected = local.get("/info").json()
    assert http.get("/info").json() == expected


def test_every_strategy_single_and_batch_equal_the_core(http, bundle):
    obs = observations(CASE, 5, seed=31)
    strategies = [s["name"] for s in http.get("/info").json()["strategies"]]
    assert len(strategies) >= 4
    for strategy in strategies:
        expected, _ = core_answer(bundle, obs, strategy, seed=3)
        r = http.post("/act", json={"observations": obs.tolist(), "strategy": strategy, "seed": 3})
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["strategy"] == strategy and len(body["agreement"]) == 5
        np.testing.assert_allclose(np.asarray(body["actions"]), expected, rtol=1e-5, atol=1e-6)
        single, _ = core_answer(bundle, obs[:1], strategy, seed=3)
        r = http.post(
            "/act", json={"observation": obs[0].tolist(), "strategy": strategy, "seed": 3}
        )
        assert r.status_code == 200, r.text
        assert isinstance(r.json()["agreement"], float)
        np.testing.assert_allclose(np.asarray(r.json()["action"]), single[0], rtol=1e-5, atol=1e-6)


def test_members_subset_and_msgpack(http, bundle):
    obs = observations(CASE, 4, seed=32)
    expected, member_actions = core_answer(bundle, obs, "average", members=[2, 4])
    r = http.post(
        "/act",
        content=msgpack.packb(
            {"observations": pack_array(obs), "members": [2, 4], "return_members": True}
        ),
        headers={"content-type": "application/msgpack"},
    )
    assert r.status_code == 200 and r.headers["content-type"] == "application/msgpack"
    body = msgpack.unpackb(r.content, object_hook=_hook)
    assert body["members"] == [2, 4]
    np.testing.assert_allclose(body["actions"], expected, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(body["member_actions"], member_actions, rtol=1e-5, atol=1e-6)


@pytest.mark.filterwarnings("ignore:overflow encountered in cast:RuntimeWarning")
def test_bad_input_is_a_helpful_4xx(http):
    rows = [row for row in BAD if row[1] == CASE]
    assert len(rows) > 50
    for name, _, content_type, body, status, message in rows:
        r = http.post("/act", content=body, headers={"content-type": content_type})
        assert r.status_code == status, (name, r.text)
        assert r.json()["status"] == status and message in r.json()["detail"], (name, r.text)
    for method, path, status in [("GET", "/act", 405), ("GET", "/nope", 404)]:
        assert http.request(method, path).status_code == status
    # --ray refuses a token, so the admin routes are off as without one
    assert http.post("/admin/reload", json={"bundle": "/x"}).status_code == 404
    assert http.post("/act", json={"observation": [0.1, 0.2, 0.3]}).status_code == 200


def test_body_limit(http):
    big = b'{"observations": [' + b"[0.1, 0.2, 0.3]," * 300_000 + b"[0, 0, 0]]}"  # ~5 MB
    r = http.post("/act", content=big, headers={"content-type": "application/json"})
    assert r.status_code == 413 and r.json()["status"] == 413


def test_websocket_episode(server, bundle):
    obs = observations(CASE, 50, seed=33)
    expected, _ = core_answer(bundle, obs, "average")
    with connect(server.url.replace("http://", "ws://") + "/act/ws") as ws:
        for t in range(50):
            ws.send(json.dumps({"observation": obs[t].tolist()}))
            reply = json.loads(ws.recv(timeout=30))
            np.testing.assert_allclose(reply["action"], expected[t], rtol=1e-5, atol=1e-6)
        ws.send(msgpack.packb({"observation": pack_array(obs[0])}))
        reply = msgpack.unpackb(ws.recv(timeout=30), object_hook=_hook)
        np.testing.assert_allclose(reply["action"], expected[0], rtol=1e-5, atol=1e-6)
        ws.send("{oops")
        assert json.loads(ws.recv(timeout=30))["status"] == 400


def test_concurrent_requests_reach_both_replicas(server, bundle):
    obs = observations(CASE, 1, seed=34)
    expected, _ = core_answer(bundle, obs, "average")

    def act(_: int) -> list[float]:
        r = httpx.post(f"{server.url}/act", json={"observation": obs[0].tolist()}, timeout=30)
        assert r.status_code == 200, r.text
        return r.json()["action"]

    with ThreadPoolExecutor(8) as pool:
        actions = list(pool.map(act, range(64)))
    np.testing.assert_allclose(np.asarray(actions), np.repeat(expected, 64, 0), rtol=1e-5)
    assert len(server.replica_pids()) == 2, server.output()[-3000:]


def test_sigterm_stops_serve_cleanly(server):
    assert server.stop() == 0
    out = server.output()
    assert "stopping: draining replicas" in out
    with pytest.raises(httpx.TransportError):
        httpx.get(f"{server.url}/healthz", timeout=2)
