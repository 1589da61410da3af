"""Client-side acting: ``RemotePolicy(url, local=True)`` and ``SeerlClient(url, local=True)`` fetch
the ensemble as one graph from a real server, act in process with ONNX Runtime (no /act request),
and fetch again when the server reloads another bundle."""

from __future__ import annotations

import time

import httpx
import numpy as np
import pytest

from clients.client import SeerlClient, SeerlError
from clients.remote import RemotePolicy
from seerl.spaces import sample_observations, space_from_json
from tests.factories import make_bundle
from tests.servers import ServerProcess

TOKEN = "local-test-token"


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    root = tmp_path_factory.mktemp("local-graph")
    first = make_bundle(root / "first", "squashed_gaussian")
    second = make_bundle(root / "second", "squashed_gaussian", seed=7)
    with ServerProcess(first, "--token", TOKEN) as running:
        running.bundles = (first, second)  # type: ignore[attr-defined]
        yield running


def act_requests(url: str) -> float:
    """POST /act requests the server has answered so far (its Prometheus counter)."""
    text = httpx.get(f"{url}/metrics", timeout=10).text
    total = 0.0
    for line in text.splitlines():
        if line.startswith("seerl_requests_total{") and 'route="/act"' in line:
            total += float(line.rsplit(" ", 1)[1])
    return total


def post_act(url: str, obs: np.ndarray, **body) -> dict:
    r = httpx.post(f"{url}/act", json={"observations": obs.tolist(), **body}, timeout=30)
    assert r.status_code == 200, r.text
    return r.json()


def test_remote_policy_acts_locally_and_follows_a_reload(server):
    url = server.url
    space = space_from_json(httpx.get(f"{url}/info", timeout=10).json()["observation_space"])
    obs = sample_observations(space, 16, np.random.default_rng(0))
    with RemotePolicy(url, local=True, refresh_s=0.2) as policy:
        before = act_requests(url)
        actions, _ = policy.predict(obs)
        one, _ = policy.predict(obs[0])
        assert act_requests(url) == before  # answered in this process, not by POST /act
        expected = post_act(url, obs, strategy=policy.strategy)
        np.testing.assert_allclose(actions, expected["actions"], rtol=0, atol=1e-5)
        np.testing.assert_allclose(one, expected["actions"][0], rtol=0, atol=1e-5)
        graphs = policy.client.local
        assert graphs is not None and graphs.bundle == expected["bundle"]

        reload = httpx.post(
            f"{url}/admin/reload",
            json={"bundle": str(server.bundles[1])},
            headers={"authorization": f"Bearer {TOKEN}"},
            timeout=60,
        )
        assert reload.status_code == 200, reload.text
        new_bundle = reload.json()["bundle"]
        deadline = time.monotonic() + 120  # the server exports the new graph (seconds)
        while graphs.bundle != new_bundle and time.monotonic() < deadline:
            policy.predict(obs)  # acting goes on with the old graph meanwhile
            time.sleep(0.05)
        assert graphs.bundle == new_bundle and graphs.refreshes == 1
        result = policy.act_batch(obs)
        assert result.bundle == new_bundle
        expected = post_act(url, obs, strategy=policy.strategy)
        assert expected["bundle"] == new_bundle
        np.testing.assert_allclose(result.actions, expected["actions"], rtol=0, atol=1e-5)


def test_seerl_client_fetches_one_graph_per_decision(server):
    with SeerlClient(server.url, local=True, refresh_s=0) as client:
        info = client.info()
        obs = np.zeros((3, *info["observation_space"]["shape"]), dtype=np.float32)
        obs[:, 0] = [0.5, -1.0, 2.0]
        local = client.act_batch(obs, strategy="density", members=[3, 4], return_members=True)
        assert local.members == [3, 4] and local.member_actions.shape == (2, 3, 1)
        expected = post_act(server.url, obs, strategy="density", members=[3, 4])
        np.testing.assert_allclose(local.actions, expected["actions"], atol=1e-5)
        single = client.act(obs[1], strategy="elimination")
        assert single.strategy == "elimination" and single.action.shape == (1,)
        assert client.local is not None and len(client.local._graphs) == 2
        assert client.local.refresh() is False  # the same bundle: nothing fetched
        with pytest.raises(ValueError, match=r"deterministic=False .* needs the server"):
            client.act_batch(obs, deterministic=False)
        with pytest.raises(SeerlError, match="422: unknown members"):
            client.act_batch(obs, members=[9])


def test_local_needs_a_local_client():
    client = SeerlClient("http://127.0.0.1:9")
    with pytest.raises(ValueError, match="SeerlClient\\(url, local=True\\)"):
        RemotePolicy(client, local=True)
    with pytest.raises(ValueError, match="refresh_s must be >= 0"):
        SeerlClient("http://127.0.0.1:9", local=True, refresh_s=-1)
    client.close()
