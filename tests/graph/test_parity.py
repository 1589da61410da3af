"""ONNX Runtime running an exported graph answers as the served ensemble does.

Every head (tests/factories.py) x every strategy of its action kind, on random observations
inside the observation space, and a format-2 bundle of mixed heads with partial normalisation.
Tolerance: continuous actions and agreement within 1e-5 (absolute; float32 forwards of two
runtimes); discrete actions exactly, majority_vote compared on the observations without a tie
(a tie is a seeded draw on the server, the smallest tied action in the graph; tested as such).
"""

from __future__ import annotations

import json
import zlib

import numpy as np
import onnx
import pytest

from seerl.graph.cli import vote_ties
from seerl.graph.export import GRAPH_FORMAT, export_onnx
from seerl.graph.onnx_policy import OnnxPolicy
from seerl.served import ServedEnsemble
from seerl.spaces import sample_observations
from seerl.strategies import strategies_for
from tests.factories import HEAD_CASES, make_bundle, make_mixed_bundle

ATOL = 1e-5
N_OBS = 256


def _cases() -> list[tuple[str, str]]:
    pairs = []
    for case, (_, _, action_space) in sorted(HEAD_CASES.items()):
        kind = "discrete" if action_space.type == "discrete" else "continuous"
        pairs += [(case, strategy) for strategy in strategies_for(kind)]
    return pairs


@pytest.fixture(scope="module")
def served(tmp_path_factory) -> dict[str, ServedEnsemble]:
    """One served bundle per head case, normalising observations where the features allow it
    (5 members, 2..4 selected; the CNN 4 members, the last a copy of the first, so that its
    random members' votes are not all ties), and the two mixed bundles."""
    root = tmp_path_factory.mktemp("parity")
    out = {}
    for case, (spec, obs_space, _) in HEAD_CASES.items():
        if spec["features"]["type"] != "flatten":
            path = make_bundle(root / case, case, m_total=4, selected=(0, 1, 2, 3), copies={3: 0})
        else:  # a discrete observation is one-hot encoded, not normalised
            path = make_bundle(root / case, case, normalize=obs_space.type == "box")
        out[case] = ServedEnsemble.load(path)
    for kind in ("continuous", "discrete"):
        out[f"mixed-{kind}"] = ServedEnsemble.load(make_mixed_bundle(root / kind, kind))
    return out


def observations(served: ServedEnsemble, name: str, n: int = N_OBS) -> np.ndarray:
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    return sample_observations(served.observation_space, n, rng)


def assert_same_answers(served: ServedEnsemble, policy: OnnxPolicy, obs: np.ndarray, **opts):
    graph = policy.act_batch(obs, return_members=True)
    ref = served.act_batch(obs, return_members=True, **opts)
    assert graph.members == ref.members and graph.strategy == ref.strategy
    assert graph.bundle == ref.bundle == served.id
    assert graph.actions.dtype == ref.actions.dtype and graph.actions.shape == ref.actions.shape
    if served.kind == "discrete":  # exactly, ties included: no seed, both give the smallest
        np.testing.assert_array_equal(graph.member_actions, ref.member_actions)
        np.testing.assert_array_equal(graph.actions, ref.actions)
        np.testing.assert_array_equal(graph.agreement, ref.agreement)
    else:
        np.testing.assert_allclose(graph.member_actions, ref.member_actions, rtol=0, atol=ATOL)
        np.testing.assert_allclose(graph.actions, ref.actions, rtol=0, atol=ATOL)
        np.testing.assert_allclose(graph.agreement, ref.agreement, rtol=0, atol=ATOL)
    return graph, ref


@pytest.mark.parametrize(("case", "strategy"), _cases())
def test_every_head_and_strategy_answers_as_the_served_ensemble(served, case, strategy):
    ensemble = served[case]
    policy = OnnxPolicy(export_onnx(ensemble, strategy=strategy))
    obs = observations(ensemble, case)
    graph, ref = assert_same_answers(ensemble, policy, obs, strategy=strategy)
    if strategy == "majority_vote":
        ties = vote_ties(ref.member_actions)
        assert (~ties).sum() >= 16  # enough observations compared
        for k in np.flatnonzero(ties):  # the graph's rule: the smallest tied action
            values, counts = np.unique(ref.member_actions[:, k], return_counts=True)
            assert graph.actions[k] == values[counts == counts.max()].min()
    # the batch axis is dynamic: one observation, and an odd batch, give the same rows (to the
    # float32 rounding of another matmul kernel)
    one = policy.act(obs[3])
    np.testing.assert_allclose(one.action, graph.actions[3], rtol=0, atol=ATOL)
    assert one.action.shape == graph.actions.shape[1:]
    np.testing.assert_allclose(policy.act_batch(obs[:7]).actions, graph.actions[:7], atol=ATOL)


@pytest.mark.parametrize("kind", ["continuous", "discrete"])
def test_a_mixed_format_2_bundle_answers_as_the_served_ensemble(served, kind):
    ensemble = served[f"mixed-{kind}"]
    # members 1 and 3 share a spec and see raw observations: one group; 0 and 2 normalise
    assert ensemble.ensemble.group_members == ((0,), (1, 3), (2,))
    for strategy in strategies_for(kind):
        policy = OnnxPolicy(export_onnx(ensemble, strategy=strategy))
        assert_same_answers(ensemble, policy, observations(ensemble, kind), strategy=strategy)


def test_members_and_params_are_part_of_the_graph(served):
    ensemble = served["squashed_gaussian"]
    obs = observations(ensemble, "params")
    for strategy, params in (("binning", {"bins": 3}), ("density", {"h": 0.5})):
        data = export_onnx(ensemble, strategy=strategy, members=[4, 2], params=params)
        policy = OnnxPolicy(data)
        assert policy.members == [4, 2] and policy.params == params
        assert_same_answers(ensemble, policy, obs, strategy=strategy, members=[4, 2], params=params)
        # a stack of only those members: the graph holds two members' weights, not three
        assert policy.act_batch(obs, return_members=True).member_actions.shape[0] == 2
    default = OnnxPolicy(export_onnx(ensemble, strategy="binning"))
    changed = default.act_batch(obs).actions != policy.act_batch(obs).actions
    assert changed.any()  # the members and params changed the answer, so the test can fail


def test_the_metadata_names_bundle_strategy_members_and_spaces(served):
    ensemble = served["deterministic"]
    data = export_onnx(ensemble, strategy="density", params={"h": 0.01})
    model = onnx.load_from_string(data)
    meta = {p.key: p.value for p in model.metadata_props}
    assert json.loads(meta["seerl.graph_format"]) == GRAPH_FORMAT
    assert meta["seerl.bundle"] == ensemble.id
    assert meta["seerl.strategy"] == "density"
    assert json.loads(meta["seerl.params"]) == {"h": 0.01}
    assert json.loads(meta["seerl.members"]) == [2, 3, 4]
    assert json.loads(meta["seerl.action_space"])["high"] == [1.0, 2.0, 3.0]
    assert json.loads(meta["seerl.observation_space"])["shape"] == [6]
    assert json.loads(meta["seerl.deterministic"]) is True
    inputs = {i.name: i for i in model.graph.input}
    dims = inputs["observation"].type.tensor_type.shape.dim
    assert not dims[0].HasField("dim_value") and dims[1].dim_value == 6  # dynamic batch axis
    assert [o.name for o in model.graph.output] == ["action", "agreement", "member_actions"]


def test_defaults_come_from_the_served_decision(served):
    ensemble = served["categorical"]
    policy = OnnxPolicy(export_onnx(ensemble))
    assert policy.strategy == ensemble.default_strategy == "majority_vote"
    assert policy.members == list(ensemble.member_indices)


def test_the_runner_refuses_what_the_graph_does_not_compute(served):
    ensemble = served["gaussian"]
    policy = OnnxPolicy(export_onnx(ensemble, strategy="average"))
    obs = observations(ensemble, "refusals", 2)
    assert policy.act_batch(obs, strategy="average", members=[2, 3, 4], seed=5).actions.shape == (
        2,
        2,
    )
    for opts, match in (
        ({"strategy": "binning"}, "strategy 'binning' asked, but this graph computes 'average'"),
        ({"members": [2, 3]}, r"members \[2, 3\] asked"),
        ({"deterministic": False}, "sampling needs the server"),
    ):
        with pytest.raises(ValueError, match=match):
            policy.act_batch(obs, **opts)
    with pytest.raises(ValueError, match="observation shape"):
        policy.act_batch(obs[:, :3])
    with pytest.raises(TypeError, match="unknown act options"):
        policy.act_batch(obs, strategyy="average")


def test_export_refuses_with_a_message(served):
    ensemble = served["gaussian"]
    with pytest.raises(ValueError, match="does not fit this bundle's continuous action space"):
        export_onnx(ensemble, strategy="majority_vote")
    with pytest.raises(ValueError, match=r"unknown members \[9\]"):
        export_onnx(ensemble, members=[9])
    with pytest.raises(ValueError, match=r"unknown params \['h'\] .* it accepts \{'bins': 5\}"):
        export_onnx(ensemble, strategy="binning", params={"h": 1.0})
    with pytest.raises(ValueError):
        export_onnx(ensemble, strategy="binning", params={"bins": 0})
    with pytest.raises(ValueError, match="not an ONNX graph"):
        OnnxPolicy(b"not a graph")
