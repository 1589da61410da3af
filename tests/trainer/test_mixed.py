"""Baseline B2 (``--baseline mixed --algos ...``): validation at the edge, a tiny real run of three
learners into one run and one format-2 bundle, selection with each member's own learner, resume,
and a continuous mix."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from seerl.bundle import load_bundle
from seerl.cli import main
from tests.trainer.mixed_runs import (
    CARTPOLE_MIX,
    mixed_train_args,
    train_mixed_cartpole,
    train_mixed_pendulum,
)
from trainer.config import TrainRequest
from trainer.learners.error_terms import evaluate_snapshot
from trainer.learners.registry import export_policy
from trainer.reservoir import Reservoir
from trainer.seeds import member_seeds, mixed_member_seeds
from trainer.selection.divergence import pairwise_kl
from trainer.snapshots.store import (
    REPLAY,
    RESERVOIR,
    list_snapshots,
    load_config,
    load_snapshot_model,
    load_transitions,
    snapshot_dir,
)
from trainer.training.learning import cycle_ends
from trainer.training.mixed import format_algos, member_algos, parse_algos
from trainer.training.train import resolve_config, train


@pytest.fixture(scope="module")
def cartpole_run(tmp_path_factory):
    return train_mixed_cartpole(tmp_path_factory.mktemp("mixed") / "run")


def test_algos_expand_in_the_order_written():
    entries = parse_algos(" a2c:2, ACER:2,acktr")
    assert format_algos(entries) == "a2c:2,acer:2,acktr:1"
    assert member_algos(entries) == ["a2c", "a2c", "acer", "acer", "acktr"]


@pytest.mark.parametrize(
    ("algos", "extra", "message"),
    [
        ("nope:1", (), "unknown algorithm 'nope'"),
        ("a2c:0", (), "the count of 'a2c' must be >= 1"),
        ("a2c:two", (), "must be an integer >= 1"),
        ("a2c:1,,acer:1", (), "empty entry"),
        ("a2c:1,a2c:2", (), "'a2c' appears twice"),
        ("a2c:1,sac:1", (), "'sac' does not fit a discrete action space"),
        ("a2c:1,acer:1", ("--algo", "a2c"), "drop --algo"),
        ("a2c:1,acer:1", ("--alpha0", "0.1"), "--alpha0 does not apply"),
        ("a2c:1,acer:1", ("--cycles", "5"), "does not match --algos a2c:1,acer:1"),
        ("a2c:1,acer:1", ("--members", "3"), "--members must be in [1, 2]"),
        ("a2c:1,acer:1", ("--set", "ppo.n_steps=8"), "'ppo', which is not in --algos"),
        ("a2c:1,acer:1", ("--set", "acer.reservoir_size=5"), "belong to the whole run"),
        ("a2c:1,acer:1", ("--set", "a2c.n_steps=512"), "member 1 (a2c, 450 env steps)"),
        ("a2c:1,acer:1", ("--set", "a2c.n_stepz=5"), "unknown a2c hyperparameters"),
    ],
)
def test_bad_mixes_fail_cleanly_writing_nothing(tmp_path, capsys, algos, extra, message):
    out = tmp_path / "run"
    args = mixed_train_args(out, *extra, env="CartPole-v1", algos=algos, timesteps=900)
    assert main(args) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--algos", "a2c:1"], "--algos only applies with --baseline mixed"),
        (["--baseline", "mixed"], "missing --algos"),
        (["--baseline", "mixed", "--algos", "a2c:1,acer:1", "--timesteps", "1"], "cannot be split"),
    ],
)
def test_algos_and_baseline_go_together(tmp_path, capsys, args, message):
    out = tmp_path / "run"
    if "--timesteps" not in args:
        args = [*args, "--timesteps", "900"]
    assert main(["train", "CartPole-v1", *args, "--out", str(out), "--no-progress"]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_members_split_the_budget_with_spawned_seeds():
    settings = {"a2c": {"n_steps": 8}, "acktr": {"n_steps": 8}, "reservoir_size": 64}

    def config(seed: int):
        return resolve_config(TrainRequest(
            "CartPole-v1", None, 1000, baseline="mixed", algos="a2c:2,acktr:1", seed=seed,
            n_envs=1, settings=settings, progress_bar=False,
        ))  # fmt: skip

    first, second = config(0), config(1)
    assert (first.algo, first.cycles, first.members, first.reservoir_size) == ("mixed", 3, 3, 64)
    members = first.member_configs
    assert [m["algo"] for m in members] == ["a2c", "a2c", "acktr"]
    assert [m["timesteps"] for m in members] == [334, 334, 332]  # c = ceil(T/M), the last to T
    # B2's own branch of SeedSequence(0): never B1's members of the same run seed
    branch = [np.random.SeedSequence(0, spawn_key=(0x4D49_5844, k)) for k in range(3)]
    mask = 2**31 - 1  # trainer.seeds.SEED_MASK: room for the per-env seed + i
    assert [m["seed"] for m in members] == [int(s.generate_state(1)[0]) & mask for s in branch]
    assert [m["seed"] for m in members] == mixed_member_seeds(0, 3)
    assert not {m["seed"] for m in members} & set(member_seeds(0, 3))
    assert not {m["seed"] for m in members} & {m["seed"] for m in second.member_configs}
    assert members[0]["hyperparameters"]["n_steps"] == 8  # a learner's own table applies
    assert members[0]["alpha0"] == pytest.approx(7e-4) and members[2]["alpha0"] == 0.25


def test_a_mixed_run_writes_one_run_and_a_format_2_bundle(cartpole_run):
    config = load_config(cartpole_run)
    assert config.baseline == "mixed" and config.algos == CARTPOLE_MIX
    records = list_snapshots(cartpole_run)
    assert [r["algo"] for r in records] == ["a2c", "acer", "acktr"]
    classes = [type(load_snapshot_model(cartpole_run, r["cycle"])[0]).__name__ for r in records]
    assert classes == ["A2C", "ACER", "ACKTR"]
    # One reservoir saw every member's env steps (not a per-member sample).
    ends = cycle_ends(config)
    offered = sum(r["step"] - (ends[k - 1] if k else 0) for k, r in enumerate(records))
    reservoir = Reservoir.load(snapshot_dir(cartpole_run, 3) / RESERVOIR)
    assert reservoir.seen == offered >= 900
    assert len(load_transitions(cartpole_run).rewards) == 200

    manifest = json.loads((cartpole_run / "bundle" / "manifest.json").read_text())
    assert manifest["format_version"] == 2
    assert manifest["algorithm"]["name"] == "mixed"
    assert manifest["algorithm"]["algos"] == CARTPOLE_MIX
    assert [m["name"] for m in manifest["algorithm"]["members"]] == ["a2c", "acer", "acktr"]
    assert [m["algorithm"] for m in manifest["members"]] == ["a2c", "acer", "acktr"]
    activations = [m["policy"]["trunk"]["activation"] for m in manifest["members"]]
    assert activations == ["tanh", "relu", "tanh"]  # ACER's own net differs from A2C's/ACKTR's
    assert manifest["policy"] is None  # no spec is shared by all

    bundle = load_bundle(cartpole_run / "bundle", members="all")
    assert bundle.algorithms == ["a2c", "acer", "acktr"]
    ensemble = bundle.ensemble()
    assert ensemble.group_members == ((0, 2), (1,))  # two architectures, two fused groups
    obs = load_transitions(cartpole_run).obs[:32]
    with torch.inference_mode():
        fused = ensemble(torch.as_tensor(obs))
    for k, record in enumerate(records):
        model, _ = load_snapshot_model(cartpole_run, record["cycle"])
        own, _ = model.predict(obs, deterministic=True)
        assert np.array_equal(fused.action[k].numpy(), own), f"member {k} ({record['algo']})"


def test_selection_uses_each_members_own_learner(cartpole_run):
    selection = json.loads((cartpole_run / "bundle" / "selection.json").read_text())
    assert selection["member_algorithms"] == ["a2c", "acer", "acktr"]
    transitions = load_transitions(cartpole_run)
    evaluations = []
    for record in list_snapshots(cartpole_run):
        model, norm = load_snapshot_model(cartpole_run, record["cycle"])
        evaluations.append(evaluate_snapshot(model, record["algo"], transitions, norm, seed=0))
    errors = np.stack([e.errors for e in evaluations])
    assert selection["t_err"] == pytest.approx(float(np.median(np.abs(errors))))
    kl = pairwise_kl([e.distribution for e in evaluations]).mean(axis=-1)
    np.testing.assert_allclose(selection["kl_mean"], kl, rtol=1e-6, atol=1e-9)
    assert kl[0, 1] > 0 and kl[1, 2] > 0


def test_an_interrupted_mixed_run_continues_with_its_member(cartpole_run, tmp_path):
    config = load_config(cartpole_run)
    run_dir = tmp_path / "run"

    class Interrupt(Exception):
        pass

    def stop_after_second(record: dict) -> None:
        if record["cycle"] == 2:
            raise Interrupt

    with pytest.raises(Interrupt):
        train(config, run_dir, on_snapshot=stop_after_second)
    assert [r["algo"] for r in list_snapshots(run_dir)] == ["a2c", "acer"]
    assert not (snapshot_dir(run_dir, 2) / REPLAY).exists()  # a finished member never resumes
    train(load_config(run_dir), run_dir, resume=True)
    records = list_snapshots(run_dir)
    assert [r["algo"] for r in records] == ["a2c", "acer", "acktr"]
    # The resumed run is the uninterrupted one: same members, same sampled transitions.
    for record in records:
        algo = record["algo"]
        resumed = export_policy(load_snapshot_model(run_dir, record["cycle"])[0], algo)[1]
        whole = export_policy(load_snapshot_model(cartpole_run, record["cycle"])[0], algo)[1]
        assert resumed.keys() == whole.keys()
        for name in resumed:
            torch.testing.assert_close(resumed[name], whole[name], msg=f"{algo} {name}")
    np.testing.assert_array_equal(load_transitions(run_dir).obs, load_transitions(cartpole_run).obs)
    assert main(["train", "--resume", str(run_dir), "--no-progress"]) == 0
    assert load_bundle(run_dir / "bundle", members="all").algorithms == ["a2c", "acer", "acktr"]


def test_a_continuous_mix_serves_in_process(tmp_path):
    from clients.local import LocalEnsemble
    from seerl.strategies import strategies_for
    from trainer.snapshots.measure import evaluate_bundle

    run_dir = train_mixed_pendulum(tmp_path / "run")
    bundle_dir = run_dir / "bundle"
    local = LocalEnsemble(bundle_dir, members="all")
    assert local.ensemble.heads == ("squashed_gaussian", "deterministic")
    assert local.ensemble.group_members == ((0,), (1,))
    info = local.info()
    assert [m["algorithm"] for m in info["members"]] == ["sac", "td3"]
    assert info["algorithm"]["algos"] == "sac:1,td3:1"
    obs = load_transitions(run_dir).obs[:16]
    records = list_snapshots(run_dir)
    for strategy in strategies_for("continuous"):
        result = local.act_batch(obs, strategy=strategy, return_members=True)
        assert result.actions.shape == (16, 1)
        assert np.all(np.abs(result.actions) <= 2.0 + 1e-6)
        for k, record in enumerate(records):
            own, _ = load_snapshot_model(run_dir, record["cycle"])[0].predict(
                obs, deterministic=True
            )
            np.testing.assert_allclose(result.member_actions[k], own, atol=1e-5)
    # Sampled member actions use each member's own head, reproducibly per seed.
    a = local.act_batch(obs, deterministic=False, seed=5, return_members=True)
    b = local.act_batch(obs, deterministic=False, seed=5, return_members=True)
    np.testing.assert_array_equal(a.member_actions, b.member_actions)
    assert np.all(np.abs(a.member_actions) <= 2.0 + 1e-6)
    assert not np.allclose(
        a.member_actions, local.act_batch(obs, return_members=True).member_actions
    )
    returns = evaluate_bundle(bundle_dir, episodes=1, max_episode_steps=20)
    assert len(returns) == 1 and np.isfinite(returns[0])


def test_the_grid_runs_a_b2_cell(tmp_path):
    from trainer.experiments.grid import RunSpec, run_one

    settings = {"policy_kwargs": {"net_arch": [8]}, "reservoir_size": 64, "a2c": {"n_steps": 16},
                "acktr": {"n_steps": 16}}  # fmt: skip
    spec = RunSpec(
        "CartPole-v1", "mixed", "b2", 0, 320, n_envs=1, settings=settings, algos="a2c:1,acktr:1",
        episodes=1, max_episode_steps=20,
    )  # fmt: skip
    result = run_one(spec, str(tmp_path / spec.name))
    assert result["run"] == "CartPole-v1__mixed__b2__seed0" and len(result["returns"]) == 1
    assert load_bundle(result["bundle"], members="all").algorithms == ["a2c", "acktr"]
    assert run_one(spec, str(tmp_path / spec.name)) == result  # done: skipped
