"""ServedEnsemble: the one served-ensemble object behind the server, the clients and the trainer.

On both shipped bundles it must answer exactly what a real ``seerl serve`` (uvicorn on
127.0.0.1) answers on ``POST /act`` and ``GET /info``, and what ``LocalEnsemble`` answers.
"""

from __future__ import annotations

import asyncio
import json
import logging
import pickle
import shutil
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest

from clients.client import ActBatchResult, ActResult
from clients.local import LocalEnsemble
from seerl.embedded import embedded_bundle
from seerl.served import ServedEnsemble
from seerl.strategies import STRATEGIES, ParamsError
from server import runtime
from tests.server.conftest import LiveServer

EMBEDDED = ("cartpole-a2c", "pendulum-sac")


def _observations(served: ServedEnsemble, n: int, seed: int) -> np.ndarray:
    shape = served.observation_space.shape
    return np.random.default_rng(seed).uniform(-1.0, 1.0, (n, *shape)).astype(np.float32)


@pytest.fixture(scope="module", params=EMBEDDED)
def served_live(request: pytest.FixtureRequest) -> Iterator[tuple[ServedEnsemble, LiveServer]]:
    """One embedded bundle loaded with every member, and a real server serving it the same way."""
    path = embedded_bundle(request.param)
    server = LiveServer(path, "--members", "all")
    try:
        yield ServedEnsemble.load(path, members="all"), server
    finally:
        server.stop()


def _requests(served: ServedEnsemble) -> list[dict]:
    some = list(served.member_indices[1:3])
    out = []
    for strategy in served.strategies:
        out.append({"strategy": strategy})
        out.append({"strategy": strategy, "members": some, "return_members": True})
        out.append({"strategy": strategy, "deterministic": False, "seed": 11})
    out.append({})  # the default strategy
    return out


def test_act_batch_equals_the_servers_act(served_live) -> None:
    served, server = served_live
    obs = _observations(served, 4, seed=3)
    for req in _requests(served):
        got = httpx.post(f"{server.url}/act", json={"observations": obs.tolist(), **req})
        assert got.status_code == 200, got.text
        body = got.json()
        mine = served.act_batch(obs, **req)
        dtype = np.int64 if served.kind == "discrete" else np.float32
        np.testing.assert_array_equal(mine.actions, np.asarray(body["actions"], dtype=dtype))
        np.testing.assert_array_equal(mine.agreement, np.asarray(body["agreement"]))
        assert mine.strategy == body["strategy"]
        assert mine.members == body["members"]
        assert mine.bundle == body["bundle"] == served.id
        if req.get("return_members"):
            np.testing.assert_array_equal(
                mine.member_actions, np.asarray(body["member_actions"], dtype=dtype)
            )
        else:
            assert mine.member_actions is None and "member_actions" not in body


def test_act_one_observation_equals_the_servers_act(served_live) -> None:
    served, server = served_live
    obs = _observations(served, 1, seed=5)[0]
    body = httpx.post(f"{server.url}/act", json={"observation": obs.tolist()}).json()
    mine = served.act(obs)
    assert mine.action.shape == tuple(served.action_space.shape)  # no batch axis
    np.testing.assert_array_equal(mine.action, np.asarray(body["action"], mine.action.dtype))
    assert mine.agreement == body["agreement"]
    with pytest.raises(ValueError, match="observation"):
        served.act(_observations(served, 2, seed=0))  # a batch: act_batch is the way


def test_info_equals_the_servers_info(served_live) -> None:
    served, server = served_live
    body = httpx.get(f"{server.url}/info").json()
    body.pop("limits")
    # the server's own settings, beside the bundle's summary: the default answer's mode, auto
    assert (body.pop("default_answer"), body.pop("auto")) == ("decision", None)
    mine = json.loads(json.dumps(served.info()))
    every = mine.pop("all_members")
    assert mine == body
    assert [m["index"] for m in every] == list(served.member_indices)  # loaded with "all"


@pytest.mark.parametrize("name", EMBEDDED)
def test_local_ensemble_is_the_served_ensemble(name: str) -> None:
    path = embedded_bundle(name)
    served, local = ServedEnsemble.load(path), LocalEnsemble(path)
    assert local.kind == served.kind
    assert local.strategies == list(served.strategies)
    assert local.default_strategy == served.default_strategy
    assert local.bundle.id == served.id
    assert local.info() == served.info()
    obs = _observations(served, 3, seed=1)
    for req in _requests(served):
        mine, theirs = served.act_batch(obs, **req), local.act_batch(obs, **req)
        np.testing.assert_array_equal(mine.actions, theirs.actions)
        np.testing.assert_array_equal(mine.agreement, theirs.agreement)
        assert (mine.strategy, mine.members) == (theirs.strategy, theirs.members)
    one = local.act(obs[0], seed=2, deterministic=False)
    assert isinstance(one, ActResult)  # the clients' result types are the core's
    assert isinstance(local.act_batch(obs), ActBatchResult)
    np.testing.assert_array_equal(
        one.action, served.act(obs[0], seed=2, deterministic=False).action
    )


# -- the default-strategy rule ----------------------------------------------------------------


def test_explicit_strategy_must_fit_the_action_kind() -> None:
    path = embedded_bundle("cartpole-a2c")
    assert ServedEnsemble.load(path, strategy="soft_vote").default_strategy == "soft_vote"
    with pytest.raises(ValueError, match=r"'average' does not fit .*discrete.*'majority_vote'"):
        ServedEnsemble.load(path, strategy="average")
    with pytest.raises(ValueError, match="does not fit"):  # the server refuses it the same way
        runtime.load(path, strategy="average")


def _with_manifest_default(tmp_path: Path, value: str | None, name: str = "cartpole-a2c") -> Path:
    path = tmp_path / "bundle"
    shutil.copytree(embedded_bundle(name), path)
    manifest = json.loads((path / "manifest.json").read_text())
    if value is None:
        del manifest["default_strategy"]
    else:
        manifest["default_strategy"] = value
    (path / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return path


def test_manifest_default_strategy_is_used_when_it_fits(tmp_path: Path) -> None:
    path = _with_manifest_default(tmp_path, "weighted_average", "pendulum-sac")
    served = ServedEnsemble.load(path)
    assert served.default_strategy == "weighted_average" != served.strategies[0]
    assert served.default_strategy_note is None
    assert runtime.load(path).default_strategy == LocalEnsemble(path).default_strategy
    assert served.act_batch(_observations(served, 2, seed=0)).strategy == "weighted_average"


@pytest.mark.parametrize(("value", "reason"), [("average", "does not fit"), (None, "names no")])
def test_unfit_or_missing_manifest_default_falls_back_with_a_note(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, value: str | None, reason: str
) -> None:
    path = _with_manifest_default(tmp_path, value)
    served = ServedEnsemble.load(path)
    assert served.default_strategy == "majority_vote" == served.strategies[0]
    assert served.default_strategy_note is not None and reason in served.default_strategy_note
    assert LocalEnsemble(path).default_strategy == "majority_vote"
    with caplog.at_level(logging.WARNING, logger="seerl.server"):
        loaded = asyncio.run(runtime.Runtime().load(path))  # what the lifespan and reload run
    assert loaded.default_strategy == "majority_vote"
    assert served.default_strategy_note in caplog.text  # the server logs why


# -- member subsets -----------------------------------------------------------------------------


def test_member_subsets() -> None:
    path = embedded_bundle("pendulum-sac")
    every = ServedEnsemble.load(path, members="all")
    two = ServedEnsemble.load(path, members=[0, 2])
    assert two.member_indices == (0, 2) and two.position == {0: 0, 2: 1}
    np.testing.assert_array_equal(two.weights, every.weights[[0, 2]])
    obs = _observations(every, 3, seed=4)
    # member 2 alone: the same answer from a 2-member and a 5-member load
    for served in (two, every):
        answer = served.act_batch(obs, members=[2], return_members=True)
        assert answer.members == [2] and answer.member_actions.shape[0] == 1
    np.testing.assert_array_equal(
        two.act_batch(obs, members=[2]).actions, every.act_batch(obs, members=[2]).actions
    )
    np.testing.assert_array_equal(
        two.act_batch(obs).actions, every.act_batch(obs, members=[0, 2]).actions
    )
    for bad, message in [([], "must not be empty"), ([0, 0], "must not repeat"), ([1], r"\[1\]")]:
        with pytest.raises(ValueError, match=message):
            two.act_batch(obs, members=bad)
    with pytest.raises(ValueError, match=r"unknown strategy 'nope'.*'average'"):
        two.act_batch(obs, strategy="nope")


# -- a request resolved once --------------------------------------------------------------------


def test_resolve_checks_a_request_once_into_one_record() -> None:
    served = ServedEnsemble.load(embedded_bundle("pendulum-sac"), members="all")
    request = served.resolve("binning", None, {"bins": 3})
    assert request.strategy is STRATEGIES["binning"] and request.name == "binning"
    assert request.params == {"bins": 3}
    assert request.members == list(served.ensemble_members)
    np.testing.assert_array_equal(request.rows, [served.position[i] for i in request.members])
    assert served.resolve("density", None).params == {"h": 1e-4}  # the defaults filled in
    assert served.resolve("average", None, {}).params == {}
    default = served.resolve(None, None)  # the decision: its strategy over its members
    assert default.name == served.default_strategy
    assert default.members == list(served.default_members or served.ensemble_members)
    some = served.resolve(None, [2, 0])  # members without a strategy: the default strategy
    assert (some.name, some.members, list(some.rows)) == (served.default_strategy, [2, 0], [2, 0])
    for params, message in [
        ({"bins": 0}, "^bins must be an int >= 1"),
        ({"bogus": 1}, r"^unknown params \['bogus'\] for strategy 'binning'; it accepts \{'bins': 5\}$"),
        ([("bins", 3)], "^params must be a mapping"),
    ]:  # fmt: skip
        with pytest.raises(ParamsError, match=message) as refused:
            served.resolve("binning", None, params)
        assert refused.value.strategy == "binning"
        again = pickle.loads(pickle.dumps(refused.value))  # it crosses processes (Ray) whole
        assert (str(again), again.strategy) == (str(refused.value), "binning")
    obs = _observations(served, 2, seed=0)
    with pytest.raises(ValueError, match=r"^bins must be an int >= 1"):  # act_batch's own
        served.act_batch(obs, strategy="binning", params={"bins": 0})
    for strategy, members, message in [
        ("nope", None, r"unknown strategy 'nope'; valid for this continuous action space"),
        ("majority_vote", None, "does not fit this bundle's continuous action space"),
        ("average", [99], r"unknown members \[99\]"),
    ]:
        with pytest.raises(ValueError, match=message):
            served.resolve(strategy, members, {"bins": 0})  # the strategy and members first


def test_selection_weights_are_checked_once_at_load(tmp_path):
    from tests.factories import make_bundle

    path = make_bundle(tmp_path / "b", "squashed_gaussian")
    manifest = json.loads((path / "manifest.json").read_text())
    manifest["members"][3]["weight"] = -0.5
    (path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="weights must be >= 0"):
        ServedEnsemble.load(path)
