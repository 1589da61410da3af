"""GET /model.onnx: the served ensemble as one graph whose ONNX Runtime answers are POST /act's."""

from __future__ import annotations

import re

import numpy as np
import pytest

from seerl.graph.cli import vote_ties
from seerl.graph.onnx_policy import OnnxPolicy
from seerl.spaces import sample_observations
from seerl.strategies import strategies_for
from tests.server.conftest import serve_in_process


@pytest.fixture(scope="module")
def app(bundles):
    with serve_in_process(bundles["squashed_gaussian"], api_key="k3y") as client:
        client.headers["x-api-key"] = "k3y"
        yield client


def _act(client, obs, **body):
    r = client.post("/act", json={"observations": obs.tolist(), **body})
    assert r.status_code == 200, r.text
    return r.json()


@pytest.mark.parametrize("strategy", strategies_for("continuous"))
def test_the_graph_answers_as_post_act(app, strategy):
    r = app.get("/model.onnx", params={"strategy": strategy})
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/octet-stream"
    policy = OnnxPolicy(r.content)
    info = app.get("/info").json()
    assert r.headers["x-seerl-bundle"] == policy.bundle == info["bundle"]
    obs = sample_observations(policy.observation_space, 64, np.random.default_rng(1))
    answer = _act(app, obs, strategy=strategy, return_members=True)
    got = policy.act_batch(obs, return_members=True)
    np.testing.assert_allclose(got.actions, np.asarray(answer["actions"]), rtol=0, atol=1e-5)
    np.testing.assert_allclose(got.agreement, answer["agreement"], rtol=0, atol=1e-5)
    np.testing.assert_allclose(got.member_actions, answer["member_actions"], atol=1e-5)
    assert got.members == answer["members"]


def test_discrete_graphs_answer_as_post_act(bundles):
    with serve_in_process(bundles["categorical"]) as client:
        for strategy in strategies_for("discrete"):
            policy = OnnxPolicy(client.get("/model.onnx", params={"strategy": strategy}).content)
            obs = sample_observations(policy.observation_space, 128, np.random.default_rng(2))
            answer = _act(client, obs, strategy=strategy, return_members=True)
            members = np.asarray(answer["member_actions"])
            got = policy.act_batch(obs).actions  # equal on every row, vote ties included
            np.testing.assert_array_equal(got, np.asarray(answer["actions"]))
            assert answer["members"] == policy.members  # the selected members, both ways
            if strategy == "majority_vote":
                assert vote_ties(members).sum() >= 4  # ties are in the comparison


def test_members_and_params_in_the_query(app):
    query = {"strategy": "binning", "members": "4,2", "params": '{"bins": 3}'}
    policy = OnnxPolicy(app.get("/model.onnx", params=query).content)
    assert (policy.members, policy.params) == ([4, 2], {"bins": 3})
    repeated = app.get(
        "/model.onnx?strategy=binning&members=4&members=2&params=%7B%22bins%22%3A3%7D"
    )
    assert (
        repeated.status_code == 200
        and repeated.headers["etag"] == app.get("/model.onnx", params=query).headers["etag"]
    )  # the same graph, from the cache
    obs = sample_observations(policy.observation_space, 32, np.random.default_rng(3))
    answer = _act(app, obs, strategy="binning", members=[4, 2], params={"bins": 3})
    np.testing.assert_allclose(policy.act_batch(obs).actions, answer["actions"], atol=1e-5)


def test_the_default_decision_is_the_bundles(app):
    policy = OnnxPolicy(app.get("/model.onnx").content)
    info = app.get("/info").json()
    assert policy.strategy == info["default_strategy"]
    assert policy.members == [m["index"] for m in info["members"]]


@pytest.mark.parametrize(
    ("query", "message"),
    [
        ({"strategy": "nope"}, "unknown strategy 'nope'"),
        ({"strategy": "soft_vote"}, "does not fit this bundle's continuous action space"),
        ({"members": "two"}, "members must be snapshot indices"),
        ({"members": "9"}, r"unknown members \[9\]"),
        ({"members": "2,2"}, "must not repeat"),
        ({"params": "{bins"}, "params must be a JSON object"),
        ({"params": "[1]"}, "params must be a JSON object"),
        ({"strategy": "density", "params": '{"bins": 3}'}, "it accepts \\{'h': 0.0001\\}"),
        ({"strategy": "binning", "params": '{"bins": 0}'}, "bins"),
    ],
)
def test_a_query_that_does_not_fit_is_a_422_saying_why(app, query, message):
    r = app.get("/model.onnx", params=query)
    assert r.status_code == 422, r.text
    assert re.search(message, r.json()["detail"]), r.json()


def test_the_api_key_guards_the_graph(app):
    r = app.get("/model.onnx", headers={"x-api-key": "wrong"})
    assert r.status_code == 401
    document = app.get("/openapi.json").json()
    assert document["paths"]["/model.onnx"]["get"]["security"] == [{"ApiKey": []}]


def test_the_strategy_query_lists_the_bundle_strategies(bundles):
    """The schema says what the handler accepts: an empty or unknown strategy is schema-invalid
    (and a 422), the bundle's own are listed."""
    with serve_in_process(bundles["categorical"]) as client:
        document = client.get("/openapi.json").json()
        params = {p["name"]: p for p in document["paths"]["/model.onnx"]["get"]["parameters"]}
        listed = params["strategy"]["schema"]["anyOf"][0]["enum"]
        assert listed == list(strategies_for("discrete"))
        for bad in ("", "average", "nope"):
            assert bad not in listed
            r = client.get("/model.onnx", params={"strategy": bad})
            assert r.status_code == 422 and "strategy" in r.json()["detail"]
