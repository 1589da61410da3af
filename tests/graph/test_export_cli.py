"""``seerl export BUNDLE --onnx OUT.onnx``: writes a checked graph, or refuses saying why."""

from __future__ import annotations

import json
import re

import numpy as np
import onnx
import pytest

from seerl.cli import main
from seerl.embedded import embedded_bundle
from seerl.graph import strategies as graph_strategies
from seerl.graph.onnx_policy import OnnxPolicy
from seerl.served import ServedEnsemble
from seerl.spaces import sample_observations
from seerl.strategies import STRATEGIES
from seerl.strategies.strategy import Strategy
from tests.factories import make_bundle


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    return make_bundle(tmp_path_factory.mktemp("cli") / "b", "squashed_gaussian", normalize=True)


def test_export_writes_a_graph_that_answers_as_the_bundle(bundle, tmp_path, capsys):
    out = tmp_path / "deep" / "policy.onnx"
    argv = ["export", str(bundle), "--onnx", str(out), "--strategy", "binning"]
    assert main([*argv, "--members", "4", "3", "--params", '{"bins": 9}']) == 0
    printed = capsys.readouterr().out
    assert f"wrote {out}" in printed and "binning over members [4, 3]" in printed
    assert "checked on 256 observations" in printed
    policy = OnnxPolicy.load(out)
    assert (policy.strategy, policy.members, policy.params) == ("binning", [4, 3], {"bins": 9})
    served = ServedEnsemble.load(bundle, members=[4, 3])
    obs = sample_observations(served.observation_space, 32, np.random.default_rng(0))
    expected = served.act_batch(obs, strategy="binning", params={"bins": 9}).actions
    np.testing.assert_allclose(policy.act_batch(obs).actions, expected, atol=1e-5)
    assert not list(out.parent.glob(".*tmp"))  # written through a temporary file, renamed


def test_an_embedded_bundle_by_name_with_its_default_answer(tmp_path, capsys):
    out = tmp_path / "cartpole.onnx"
    assert main(["export", "cartpole-a2c", "--onnx", str(out)]) == 0
    meta = {p.key: p.value for p in onnx.load(str(out)).metadata_props}
    manifest = json.loads((embedded_bundle("cartpole-a2c") / "manifest.json").read_text())
    assert meta["seerl.bundle"] == manifest["bundle_id"]
    assert meta["seerl.strategy"] == manifest["default_strategy"]
    # the default answer: the decision's members (here the winning snapshot alone)
    selected = [m["index"] for m in manifest["members"] if m["selected"]]
    assert json.loads(meta["seerl.members"]) == (manifest.get("default_members") or selected)
    assert json.loads(meta["seerl.env"])["id"] == "CartPole-v1"


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--strategy", "majority_vote"], "does not fit this bundle's continuous action space"),
        (["--members", "9"], r"unknown members \[9\]"),
        (["--params", "{bins: 3}"], "--params must be a JSON object"),
        (["--params", "[3]"], "--params must be a JSON object, got list"),
        (["--strategy", "density", "--params", '{"bins": 3}'], "it accepts \\{'h': 0.0001\\}"),
    ],
)
def test_bad_arguments_are_refused_with_a_message(bundle, tmp_path, capsys, extra, message):
    out = tmp_path / "x.onnx"
    assert main(["export", str(bundle), "--onnx", str(out), *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("seerl export: error:")
    assert re.search(message, err), err
    assert not out.exists()


def test_a_missing_bundle_is_refused(tmp_path, capsys):
    assert main(["export", str(tmp_path / "nope"), "--onnx", str(tmp_path / "x.onnx")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_a_strategy_that_is_no_tensor_program_is_refused_with_the_reason(
    bundle, tmp_path, capsys, monkeypatch
):
    record = Strategy(
        "seeded_pick", "continuous", {}, "a member drawn from the seed", lambda a, c: a
    )
    monkeypatch.setitem(STRATEGIES, "seeded_pick", record)
    monkeypatch.setitem(
        graph_strategies.NOT_TENSOR_PROGRAMS, "seeded_pick", "it draws from the request seed"
    )
    out = tmp_path / "x.onnx"
    argv = ["export", str(bundle), "--onnx", str(out), "--strategy", "seeded_pick"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "'seeded_pick' cannot be exported as a graph: it draws from the request seed" in err
    assert not out.exists()


def test_help_lists_the_command_and_its_options(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "export" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["export", "--help"])
    text = capsys.readouterr().out
    for option in ("--onnx", "--strategy", "--members", "--params", "--no-check"):
        assert option in text


def test_an_explicit_strategy_means_the_selected_members_everywhere(tmp_path, capsys):
    """cartpole-a2c: the decision serves one snapshot, the selection holds three. Naming
    majority_vote without members means the selected members in ``seerl export``, the graph
    export and ``POST /act`` alike, and the graph answers as /act on every observation (before,
    the export combined the decision's one snapshot and differed on 6 of 16)."""
    served = ServedEnsemble.load(embedded_bundle("cartpole-a2c"))
    selected = [m["index"] for m in served.bundle.members if m.get("selected")]
    assert list(served.default_members or ()) != selected  # the two readings differ here
    out = tmp_path / "vote.onnx"
    assert main(["export", "cartpole-a2c", "--onnx", str(out), "--strategy", "majority_vote"]) == 0
    capsys.readouterr()
    policy = OnnxPolicy.load(out)
    assert policy.members == selected == list(served.ensemble_members)
    obs = sample_observations(served.observation_space, 256, np.random.default_rng(16))
    ref = served.act_batch(obs, strategy="majority_vote")
    assert ref.members == selected
    np.testing.assert_array_equal(policy.act_batch(obs).actions, ref.actions)
    alone = served.act_batch(obs, members=served.default_members)  # the decision's answer
    assert (alone.actions != ref.actions).any()  # so the test tells the two readings apart
