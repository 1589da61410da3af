"""GET /info, /healthz, /readyz, /metrics, /docs, and the optional API key."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from seerl.bundle import load_bundle
from seerl.spaces import space_from_json
from seerl.strategies import strategies_for
from server.app import create_app
from server.settings import ServerSettings
from tests.server.conftest import serve_in_process


@pytest.mark.parametrize("case", ["squashed_gaussian", "categorical", "cnn_categorical"])
def test_info_fields(clients, bundles, case):
    info = clients[case].get("/info").json()
    bundle = load_bundle(bundles[case])
    assert info["bundle"] == bundle.id
    assert info["env"] == {"id": f"Test-{case}-v0", "kwargs": {}, "wrappers": []}
    assert space_from_json(info["observation_space"]).shape == bundle.observation_space.shape
    assert info["action_space"]["type"] in ("box", "discrete")
    assert info["algorithm"]["name"] == "test"
    assert [m["index"] for m in info["members"]] == bundle.member_indices
    for m in info["members"]:
        assert {"index", "cycle", "step", "weight"} <= set(m)
    names = [s["name"] for s in info["strategies"]]
    # every registered strategy of the action kind, in the registry's order (whose names
    # tests/test_strategies.py pins): a strategy added to the registry is listed with no edit here
    assert names == strategies_for(info["action_space"]["type"])
    assert info["default_strategy"] in names
    params = {s["name"]: s["params"] for s in info["strategies"]}
    if "binning" in params:
        assert params["binning"] == {"bins": 5} and params["density"] == {"h": 1e-4}
    assert info["limits"]["max_batch"] == 1024


def test_image_bounds_are_compact_and_still_readable(clients):
    info = clients["cnn_categorical"].get("/info").json()
    space = space_from_json(info["observation_space"])
    assert info["observation_space"]["low"] == 0.0 and space.high.shape == (4, 84, 84)


def test_members_all_loads_every_member(bundles):
    with serve_in_process(bundles["squashed_gaussian"], members="all") as client:
        info = client.get("/info").json()
        assert [m["index"] for m in info["members"]] == [0, 1, 2, 3, 4]
        assert [m["selected"] for m in info["members"]] == [False, False, True, True, True]


def test_server_strategy_overrides_the_bundle_default(bundles):
    with serve_in_process(bundles["squashed_gaussian"], strategy="elimination") as client:
        assert client.get("/info").json()["default_strategy"] == "elimination"
        r = client.post("/act", json={"observation": [0, 0, 0]})
        assert r.json()["strategy"] == "elimination"


def test_a_strategy_that_does_not_fit_fails_at_startup(bundles):
    app = create_app(ServerSettings(bundle=bundles["categorical"], strategy="average"))
    with pytest.raises(Exception, match="does not fit"), TestClient(app):
        pass


def test_readyz_is_503_until_loaded_then_200(bundles):
    app = create_app(ServerSettings(bundle=bundles["squashed_gaussian"]))
    client = TestClient(app)  # not entered: the lifespan has not loaded the bundle
    r = client.get("/readyz")
    assert r.status_code == 503 and r.json()["status"] == "loading"
    assert client.get("/healthz").status_code == 200
    act = client.post("/act", json={"observation": [0, 0, 0]})
    assert act.status_code == 503 and "not ready" in act.json()["detail"]
    assert act.headers["retry-after"] == "1"
    assert client.get("/info").status_code == 503
    with client:
        r = client.get("/readyz")
        assert (
            r.status_code == 200
            and r.json()["bundle"] == load_bundle(bundles["squashed_gaussian"]).id
        )


def test_metrics_content(bundles):
    with serve_in_process(bundles["squashed_gaussian"]) as client:
        for strategy in ("average", "density", "density"):
            client.post("/act", json={"observation": [0, 0, 0], "strategy": strategy})
        client.post("/act", json={"observations": [[0, 0, 0]] * 7})
        client.post("/act", json={"observation": [0, 0]})
        client.post("/act", json={"observation": [0, 0, 0], "strategy": "no-such"})
        r = client.get("/metrics")
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
        text = r.text
    assert 'seerl_requests_total{status="200",strategy="density",transport="http"} 2.0' in text
    assert 'seerl_requests_total{status="200",strategy="average",transport="http"} 2.0' in text
    assert 'seerl_requests_total{status="422",strategy="invalid",transport="http"} 1.0' in text
    assert 'seerl_request_latency_seconds_count{strategy="density",transport="http"} 2.0' in text
    assert "seerl_forward_seconds_count 4.0" in text  # warm-up and refused requests: no metrics
    assert 'seerl_forward_batch_observations_bucket{le="8.0"} 4.0' in text
    assert 'seerl_forward_batch_observations_bucket{le="4.0"} 3.0' in text
    assert 'seerl_errors_total{route="/act",status="422"} 2.0' in text
    assert "seerl_bundle_info{bundle=" in text


def test_two_apps_do_not_share_metrics(bundles):
    with (
        serve_in_process(bundles["squashed_gaussian"]) as a,
        serve_in_process(bundles["squashed_gaussian"]) as b,
    ):
        a.post("/act", json={"observation": [0, 0, 0]})
        assert "seerl_forward_seconds_count 1.0" in a.get("/metrics").text
        assert "seerl_forward_seconds_count 0.0" in b.get("/metrics").text


def test_docs_and_openapi(clients):
    client = clients["squashed_gaussian"]
    assert client.get("/docs").status_code == 200
    schema = client.get("/openapi.json").json()
    act = schema["paths"]["/act"]["post"]
    assert set(act["requestBody"]["content"]) == {"application/json", "application/msgpack"}
    body = act["requestBody"]["content"]["application/json"]["schema"]
    assert body == {"$ref": "#/components/schemas/ActRequest"}
    assert "observations" in schema["components"]["schemas"]["ActRequest"]["properties"]
    assert {"/info", "/healthz", "/readyz", "/metrics"} <= set(schema["paths"])


def test_api_key(bundles):
    with serve_in_process(bundles["squashed_gaussian"], api_key="k3y") as client:
        assert client.post("/act", json={"observation": [0, 0, 0]}).status_code == 401
        assert client.get("/info", headers={"x-api-key": "nope"}).status_code == 401
        ok = client.post("/act", json={"observation": [0, 0, 0]}, headers={"x-api-key": "k3y"})
        assert ok.status_code == 200
        assert client.get("/healthz").status_code == 200  # probes stay open
        assert client.get("/metrics").status_code == 200
        with client.websocket_connect("/act/ws", headers={"x-api-key": "k3y"}) as ws:
            ws.send_json({"observation": [0, 0, 0]})
            assert "action" in ws.receive_json()
