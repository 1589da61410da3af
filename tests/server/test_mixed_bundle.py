"""A format-2 bundle of three learners (a real B2 run: A2C, ACER, ACKTR on CartPole) served by a
real uvicorn: /info per member, /act with every discrete strategy, member actions equal to each
member's own policy; and a format-1 bundle still serves."""

from __future__ import annotations

import json
import shutil

import httpx
import numpy as np
import pytest

from seerl.embedded import embedded_bundle
from seerl.strategies import strategies_for
from tests.server.conftest import LiveServer, core_answer, serve_in_process
from tests.trainer.mixed_runs import train_mixed_cartpole
from trainer.snapshots.store import list_snapshots, load_snapshot_model, load_transitions


@pytest.fixture(scope="module")
def mixed_run(tmp_path_factory):
    return train_mixed_cartpole(tmp_path_factory.mktemp("mixed-served") / "run")


@pytest.fixture(scope="module")
def mixed_server(mixed_run):
    server = LiveServer(mixed_run / "bundle", "--members", "all")
    try:
        yield server
    finally:
        server.stop()


def test_info_lists_each_members_algorithm(mixed_server):
    info = httpx.get(f"{mixed_server.url}/info", timeout=10).json()
    assert info["format_version"] == 2
    assert info["algorithm"]["name"] == "mixed"
    assert info["algorithm"]["algos"] == "a2c:1,acer:1,acktr:1"
    assert [m["algorithm"] for m in info["members"]] == ["a2c", "acer", "acktr"]
    assert [m["policy"]["trunk"]["activation"] for m in info["members"]] == ["tanh", "relu", "tanh"]
    assert info["policy"] is None  # the members share no spec
    assert [s["name"] for s in info["strategies"]] == strategies_for("discrete")


@pytest.mark.parametrize("strategy", ["majority_vote", "soft_vote"])
def test_act_combines_each_members_own_policy(mixed_server, mixed_run, strategy):
    obs = load_transitions(mixed_run).obs[:24]
    body = {"observations": obs.tolist(), "strategy": strategy, "return_members": True}
    r = httpx.post(f"{mixed_server.url}/act", json=body, timeout=10)
    assert r.status_code == 200, r.text
    answer = r.json()
    members = np.asarray(answer["member_actions"])
    assert members.shape == (3, 24) and answer["members"] == [0, 1, 2]
    for k, record in enumerate(list_snapshots(mixed_run)):
        model, _ = load_snapshot_model(mixed_run, record["cycle"])
        own, _ = model.predict(obs, deterministic=True)
        assert np.array_equal(members[k], own), f"member {k} ({record['algo']})"
    expected, _ = core_answer(mixed_run / "bundle", obs, strategy, load="all")
    assert answer["actions"] == expected.tolist()
    one = httpx.post(
        f"{mixed_server.url}/act",
        json={"observation": obs[0].tolist(), "strategy": strategy, "members": [1, 2]},
        timeout=10,
    ).json()
    assert one["action"] in (0, 1) and one["members"] == [1, 2]


def test_sampled_member_actions_are_seeded(mixed_server, mixed_run):
    obs = load_transitions(mixed_run).obs[:8].tolist()
    body = {"observations": obs, "deterministic": False, "seed": 3, "return_members": True}
    first = httpx.post(f"{mixed_server.url}/act", json=body, timeout=10).json()
    again = httpx.post(f"{mixed_server.url}/act", json=body, timeout=10).json()
    assert first["member_actions"] == again["member_actions"]
    assert set(np.ravel(first["member_actions"])) <= {0, 1}


def test_a_format_1_bundle_still_serves(tmp_path):
    # the shipped cartpole-a2c rewritten as a format 1 manifest (no per-member fields)
    path = tmp_path / "v1"
    shutil.copytree(embedded_bundle("cartpole-a2c"), path)
    manifest = json.loads((path / "manifest.json").read_text())
    manifest["format_version"] = 1
    for member in manifest["members"]:
        member.pop("algorithm", None)
    (path / "manifest.json").write_text(json.dumps(manifest))
    with serve_in_process(path) as client:
        info = client.get("/info").json()
        assert info["format_version"] == 1
        assert {m["algorithm"] for m in info["members"]} == {"a2c"}
        assert info["policy"]["head"]["type"] == "categorical"
        r = client.post("/act", json={"observation": [0.0, 0.0, 0.0, 0.0], "strategy": "soft_vote"})
        assert r.status_code == 200 and r.json()["action"] in (0, 1)
