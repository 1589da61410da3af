"""Serve what wins, measured: snapshot returns, eval-return, the weight average, the decision.

One real A2C run on CartPole (``seerl train`` as a user types it) feeds every test; the served
answers are checked in-process and over a real ``seerl serve`` on 127.0.0.1.
"""

from __future__ import annotations

import json
from pathlib import Path

import httpx
import numpy as np
import pytest
import torch

from clients.evaluate import EvalConfig, evaluate
from clients.local import LocalEnsemble
from seerl.bundle import load_bundle, read_manifest
from seerl.cli import main
from seerl.episodes import Candidate, episode_seeds, play
from seerl.served import ServedEnsemble
from tests.servers import ServerProcess
from trainer.selection.select import select_and_export
from trainer.snapshots.store import list_snapshots


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("decision") / "cartpole"
    argv = ["train", "CartPole-v1", "--algo", "a2c", "--timesteps", "4000", "--cycles", "4"]
    argv += ["--members", "2", "--seed", "3", "--no-progress", "--out", str(out)]
    argv += ["--eval-episodes", "6", "--decide-episodes", "8", "--confirm-episodes", "5"]
    assert main(argv) == 0
    return out


@pytest.fixture(scope="module")
def manifest(run_dir: Path) -> dict:
    return read_manifest(run_dir / "bundle")


def test_every_snapshot_has_a_measured_return_on_shared_seeds(run_dir: Path) -> None:
    records = list_snapshots(run_dir)
    assert len(records) == 4
    for record in records:
        measured = record["eval"]
        assert measured["episodes"] == 6
        assert measured["seeds"] == episode_seeds("snapshot", 6)  # paired: the same for all
        assert len(measured["returns"]) == len(measured["lengths"]) == 6
        assert measured["env_steps"] == sum(measured["lengths"])
        # CartPole pays 1 per step: a return is its episode's length
        assert measured["returns"] == [float(n) for n in measured["lengths"]]


def test_measured_return_is_what_the_bundle_member_scores(run_dir: Path) -> None:
    """The training-time number is the served member's, on the same seeds (one evaluator)."""
    served = ServedEnsemble.load(run_dir / "bundle", members="all")
    env = served.bundle.manifest["env"]
    for record in list_snapshots(run_dir):
        k = int(record["index"])
        (episodes,) = play(served, env, [Candidate("m", None, (k,))], record["eval"]["seeds"])
        assert episodes.returns == record["eval"]["returns"], k


def test_eval_return_chooses_the_highest_measured_returns(run_dir: Path, manifest: dict) -> None:
    measured = {int(r["index"]): np.mean(r["eval"]["returns"]) for r in list_snapshots(run_dir)}
    ranked = sorted(measured, key=lambda k: (measured[k], k), reverse=True)
    chosen = [int(m["index"]) for m in manifest["members"] if m.get("selected")]
    assert sorted(chosen) == sorted(ranked[:2])
    assert manifest["selection"]["selector"] == "eval-return"
    # the QP is still solved and its weights are the bundle's
    selection = json.loads((run_dir / "bundle" / "selection.json").read_text())
    snapshots = [m for m in manifest["members"] if m.get("kind", "snapshot") == "snapshot"]
    assert [m["weight"] for m in snapshots] == pytest.approx(selection["w"])
    assert selection["measured_returns"] == pytest.approx([measured[k] for k in sorted(measured)])


def test_weight_average_member_is_the_mean_of_the_chosen(manifest: dict, run_dir: Path) -> None:
    (average,) = [m for m in manifest["members"] if m.get("kind") == "weight-average"]
    chosen = sorted(int(m["index"]) for m in manifest["members"] if m.get("selected"))
    assert average["averages"] == chosen and average["selected"] is False
    assert average["index"] == 4  # after the snapshots 0..3
    bundle = load_bundle(run_dir / "bundle", members=[*chosen, average["index"]])
    weights = bundle.read_member_weights()
    for name, tensor in weights[-1].items():
        mean = torch.stack([w[name] for w in weights[:-1]]).mean(0)
        torch.testing.assert_close(tensor, mean, rtol=1e-6, atol=1e-7)


def test_the_decision_serves_its_best_candidate(manifest: dict, run_dir: Path) -> None:
    decision = manifest["decision"]
    candidates = decision["candidates"]
    names = [c["name"] for c in candidates]
    # every snapshot, the weight average, each discrete strategy over the two chosen members
    assert names == [
        "majority_vote", "soft_vote", "weight average",
        "snapshot 3", "snapshot 2", "snapshot 1", "snapshot 0",
    ]  # fmt: skip
    best = max(c["mean"] for c in candidates)
    first_best = next(c for c in candidates if c["mean"] == best)
    assert decision["winner"]["name"] == first_best["name"]
    assert manifest["default_members"] == decision["winner"]["members"]
    assert manifest["default_strategy"] == decision["winner"]["strategy"]
    assert all(c["episodes"] == 8 for c in candidates)
    lo, hi = decision["decision_seeds"]
    assert [lo, hi] == [episode_seeds("decision", 8)[0], episode_seeds("decision", 8)[-1]]
    # confirmation: fresh seeds, the winner and the last snapshot (one row if they are one)
    confirmation = decision["confirmation"]
    assert {c["name"] for c in confirmation} <= {decision["winner"]["name"], "snapshot 3"}
    assert "snapshot 3" in {c["name"] for c in confirmation}
    assert decision["confirmation_seeds"][0] > hi


def test_decision_table_is_what_seerl_evaluate_measures(manifest: dict, run_dir: Path) -> None:
    """seerl evaluate on the decision's seeds gives the decision's numbers (one evaluator)."""
    selection = json.loads((run_dir / "bundle" / "selection.json").read_text())
    full = {c["name"]: c for c in selection["decision"]["candidates"]}
    chosen = [int(m["index"]) for m in manifest["members"] if m.get("selected")]
    first = selection["decision"]["decision_seeds"][0]
    config = EvalConfig(
        episodes=8, seed=first, strategies=["majority_vote"], members=chosen, progress=False
    )
    doc = evaluate(LocalEnsemble(run_dir / "bundle", members="all"), config)
    rows = {r["name"]: r for r in doc["results"]}
    assert rows["majority_vote"]["members"] == chosen
    assert rows["majority_vote"]["returns"] == full["majority_vote"]["returns"]
    for k in chosen:
        assert rows[f"member {k}"]["returns"] == full[f"snapshot {k}"]["returns"]


def test_default_answer_in_process_and_over_http(manifest: dict, run_dir: Path) -> None:
    winner = manifest["decision"]["winner"]
    chosen = [int(m["index"]) for m in manifest["members"] if m.get("selected")]
    served = ServedEnsemble.load(run_dir / "bundle")
    obs = np.zeros((1, 4), dtype=np.float32)
    assert served.act_batch(obs).members == winner["members"]
    assert served.act_batch(obs, strategy="soft_vote").members == chosen
    with ServerProcess(run_dir / "bundle") as server:
        info = httpx.get(f"{server.url}/info").json()
        assert info["default_members"] == winner["members"]
        assert info["default_strategy"] == winner["strategy"]
        assert info["decision"]["winner"] == winner
        assert [c["name"] for c in info["decision"]["candidates"]][:2] == [
            "majority_vote",
            "soft_vote",
        ]
        answer = httpx.post(f"{server.url}/act", json={"observation": [0.0] * 4}).json()
        assert answer["members"] == winner["members"]
        assert answer["strategy"] == winner["strategy"]
        swapped = httpx.post(
            f"{server.url}/act", json={"observation": [0.0] * 4, "strategy": "soft_vote"}
        ).json()
        assert swapped["members"] == chosen and swapped["strategy"] == "soft_vote"
        # the same evaluator over HTTP (one request per candidate per step, per episode for
        # votes) gives the decision's numbers on the decision's seeds
        selection = json.loads((run_dir / "bundle" / "selection.json").read_text())
        full = {c["name"]: c for c in selection["decision"]["candidates"]}
        first = selection["decision"]["decision_seeds"][0]
        from clients.client import SeerlClient

        with SeerlClient(server.url) as client:
            doc = evaluate(
                client,
                EvalConfig(episodes=8, seed=first, strategies=["majority_vote", "soft_vote"],
                           references=False, progress=False),
            )  # fmt: skip
        for row in doc["results"]:
            assert row["members"] == chosen
            assert row["returns"] == full[row["name"]]["returns"], row["name"]
        page = httpx.get(f"{server.url}/").text
        assert 'id="decision-panel"' in page
        assert f"the best mean, {winner['name']}, answers" in page


def test_decide_episodes_zero_keeps_the_selection_default(run_dir: Path, tmp_path: Path) -> None:
    out = select_and_export(run_dir, out_dir=tmp_path / "plain", decide_episodes=0, progress=False)
    manifest = read_manifest(out)
    assert "decision" not in manifest and "default_members" not in manifest
    chosen = [int(m["index"]) for m in manifest["members"] if m.get("selected")]
    answer = ServedEnsemble.load(out).act_batch(np.zeros((1, 4), dtype=np.float32))
    assert answer.members == chosen and answer.strategy == "majority_vote"


def test_qp_stays_one_flag_away(run_dir: Path, tmp_path: Path) -> None:
    out = select_and_export(
        run_dir, out_dir=tmp_path / "qp", selector="qp", decide_episodes=0, progress=False
    )
    manifest = read_manifest(out)
    selection = json.loads((out / "selection.json").read_text())
    assert manifest["selection"]["selector"] == "qp"
    w = np.asarray(selection["w"])
    chosen = [int(m["index"]) for m in manifest["members"] if m.get("selected")]
    top = sorted(range(len(w)), key=lambda i: (w[i], i), reverse=True)[:2]
    assert sorted(chosen) == sorted(top)


def test_the_printed_table_says_who_chose_and_what_is_served(manifest: dict) -> None:
    from seerl.selection_table import format_selection_table

    text = format_selection_table(manifest)
    assert text.startswith("selection: eval-return, m = 2 of M = 4 snapshots")
    assert "top-m measured return" in text
    assert "weight average of members" in text
    assert f"{manifest['decision']['winner']['name']}  <- served by default" in text
    assert "confirmation: 5 fresh episodes" in text


def test_bad_episode_counts_are_refused(run_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="--decide-episodes must be an integer >= 0"):
        select_and_export(run_dir, out_dir=tmp_path / "x", decide_episodes=-1, progress=False)
    assert not (tmp_path / "x").exists()


def test_seerl_evaluate_has_a_row_for_the_default_answer(manifest: dict, run_dir: Path) -> None:
    selection = json.loads((run_dir / "bundle" / "selection.json").read_text())
    decision = selection["decision"]
    winner = decision["winner"]
    config = EvalConfig(
        episodes=8, seed=decision["decision_seeds"][0], strategies=["soft_vote"], progress=False
    )
    doc = evaluate(LocalEnsemble(run_dir / "bundle"), config)
    first = doc["results"][0]
    assert first["name"] == f"default ({winner['name']})" and first["kind"] == "default"
    assert first["members"] == winner["members"] and first["strategy"] == winner["strategy"]
    full = {c["name"]: c for c in decision["candidates"]}
    assert first["returns"] == full[winner["name"]]["returns"]


def test_rank_by_cvar10_serves_the_best_tail(run_dir: Path, tmp_path: Path) -> None:
    """`seerl select --rank-by cvar10`: the winner has the best mean of its worst 10 % of the
    decision's episodes (the same episodes as the mean's ranking: the seeds are the decision's)."""
    out = tmp_path / "tail"
    argv = ["select", str(run_dir), "--rank-by", "cvar10", "--decide-episodes", "10"]
    assert main([*argv, "--confirm-episodes", "0", "--out", str(out), "--quiet"]) == 0
    manifest = read_manifest(out)
    decision = manifest["decision"]
    assert decision["rank_by"] == "cvar10"
    full = json.loads((out / "selection.json").read_text())["decision"]["candidates"]
    worst = {c["name"]: float(np.mean(sorted(c["returns"])[:1])) for c in full}  # 10 % of 10
    assert [c["cvar10"] for c in decision["candidates"]] == pytest.approx(list(worst.values()))
    best = max(worst.values())
    assert decision["winner"]["name"] == next(n for n, v in worst.items() if v == best)
    assert manifest["default_members"] == decision["winner"]["members"]
    with pytest.raises(SystemExit):  # argparse names the two choices
        main([*argv[:2], "--rank-by", "median", "--out", str(tmp_path / "x")])


def test_the_tail_ranks_otherwise_than_the_mean() -> None:
    from seerl.episodes import Episodes
    from trainer.selection.decision import _winner

    steady = Episodes(Candidate("steady", "majority_vote", (0,)), list(range(10)))
    steady.returns = [100.0] * 10
    risky = Episodes(Candidate("risky", "majority_vote", (1,)), list(range(10)))
    risky.returns = [200.0] * 9 + [-50.0]  # mean 175, but one episode in ten falls
    assert _winner([steady, risky], "mean").candidate.name == "risky"
    assert _winner([steady, risky], "cvar10").candidate.name == "steady"
