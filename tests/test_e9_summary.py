"""E9's report generator (experiments/e9/summarize.py) on a small made-up set of per-run JSON.

The fixture is written in the layout ``experiments/evaluate_runs.py`` writes; its returns are
invented for the test and live only in tmp_path.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.scripts import load_script

ROOT = Path(__file__).resolve().parents[1]
REPS = 100  # bootstrap resamples: enough to exercise the seeded intervals, fast


S = load_script("experiments/e9/summarize.py", "e9_summarize")
RR, FW = "RoadRunnerNoFrameskip-v4", "FreewayNoFrameskip-v4"


def run_doc(env, method, seed, returns, *, decision=None, eval_episodes=None, decide=None):
    """A per-run JSON as evaluate_runs.py writes it (the keys the report reads, and the rest)."""
    name = f"{env}__rainbow__{method}__seed{seed}"
    if not any(k.startswith("member/") for k in returns):  # a plain run: one snapshot
        returns = {**returns, "ensemble/majority_vote": returns["default"],
                   "member/0": returns["default"]}  # fmt: skip
    members = sorted(int(k.split("/")[1]) for k in returns if k.startswith("member/"))
    selected = members[-3:] if len(members) > 1 else members
    n = len(returns["default"])
    spec = {
        "env_id": env, "algo": "rainbow", "method": method, "seed": seed, "timesteps": 100_000,
        "cycles": 5, "members": None, "selector": "qp" if method == "seerl-paper" else "last-m",
        "eval_episodes": eval_episodes, "decide_episodes": decide, "confirm_episodes": None,
        "settings": {}, "episodes": 10, "eval_seed": 600000,
    }  # fmt: skip
    return name, {
        "bundle": f"/runs/{name}/bundle",
        "bundle_id": "test",
        "kind": "discrete",
        "members": members,
        "selected": selected,
        "weights": [1.0] * len(members),
        "last_member": members[-1],
        "default": {"strategy": "majority_vote", "members": selected},
        "episodes": n,
        "subset_episodes": n,
        "seed": 600000,
        "env_steps": 1000 * len(returns),
        "env_steps_per_policy": {k: 1000 for k in returns},
        "returns": returns,
        "lengths": {k: [100] * len(v) for k, v in returns.items()},
        "mean": {k: sum(v) / len(v) for k, v in returns.items()},
        "run": name,
        "spec": spec,
        "train_seconds": 2000.0 + seed,
        "selection": {"selector": spec["selector"], "chosen": selected, "measured_returns": None},
        "kl_mean": None,
        "decision": decision,
        "eval_seconds": 30.0,
    }


def flat(value, n=12):
    return [float(value)] * n


def write_fixture(results: Path) -> None:
    results.mkdir(parents=True)
    snapshots = {  # the same snapshots in a seed's seerl and seerl-paper runs
        0: {"member/0": flat(50), "member/1": flat(400), "member/2": flat(350)},
        1: {"member/0": flat(500), "member/1": flat(100), "member/2": flat(120)},
    }
    decision = {
        "winner": {"name": "majority_vote", "kind": "strategy", "strategy": "majority_vote"},
        "env_steps": 12_345,
    }
    docs = [
        # plain: the first 10 episodes differ from the rest (the paper's 10-episode figure)
        run_doc(RR, "plain", 0, {"default": [*flat(100, 10), 1000.0, 1000.0]}, eval_episodes=0,
                decide=0),
        run_doc(RR, "plain", 1, {"default": flat(200)}, eval_episodes=0, decide=0),
        run_doc(RR, "seerl", 0, {"default": flat(300), "ensemble/majority_vote": flat(300),
                                 **snapshots[0]}, decision=decision),
        run_doc(RR, "seerl", 1, {"default": flat(150), "ensemble/majority_vote": flat(150),
                                 **snapshots[1]}, decision=decision),
        # the paper's protocol is read from majority vote, not from the default
        run_doc(RR, "seerl-paper", 0, {"default": flat(999), "ensemble/majority_vote": flat(260),
                                       **snapshots[0]}, eval_episodes=0, decide=0),
        run_doc(RR, "seerl-paper", 1, {"default": flat(999), "ensemble/majority_vote": flat(210),
                                       **snapshots[1]}, eval_episodes=0, decide=0),
        run_doc(FW, "plain", 0, {"default": flat(20)}, eval_episodes=0, decide=0),
        run_doc(FW, "plain", 1, {"default": flat(21)}, eval_episodes=0, decide=0),
        run_doc(FW, "seerl", 0, {"default": flat(22), "member/0": flat(10), "member/1": flat(22)},
                decision=decision),
        run_doc(FW, "seerl", 1, {"default": flat(21), "member/0": flat(23), "member/1": flat(21)},
                decision=decision),
    ]  # fmt: skip
    for name, doc in docs:
        (results / f"{name}.json").write_text(json.dumps(doc, indent=1) + "\n")
    (results / "PongNoFrameskip-v4__rainbow__plain__seed0.json").write_text("{}\n")


@pytest.fixture(scope="module")
def fixture_dir(tmp_path_factory):
    base = tmp_path_factory.mktemp("e9")
    write_fixture(base / "results")
    return base


@pytest.fixture(scope="module")
def tables(fixture_dir):
    """The per-game tables (no statistics: these need no rliable)."""
    runs, ignored = S.load_runs(fixture_dir / "results")
    return runs, ignored, S.game_tables(runs)


@pytest.fixture(scope="module")
def report(fixture_dir):
    """The whole report, written twice into two directories."""
    for out in ("a", "b"):
        assert S.main(["--results", str(fixture_dir / "results"), "--out", str(fixture_dir / out),
                       "--reps", str(REPS)]) == 0  # fmt: skip
    return fixture_dir, json.loads((fixture_dir / "a" / "summary.json").read_text())


def test_human_normalised_scores_are_hand_computed(tables):
    _, _, games = tables
    rr = games["RoadRunner"]["rows"]
    plain0 = rr["plain DER"]["per_seed"]["0"]
    assert plain0["mean"] == pytest.approx(250.0)  # (10 x 100 + 2 x 1000) / 12
    assert plain0["hns"] == pytest.approx((250.0 - 11.5) / (7845.0 - 11.5))
    fw = games["Freeway"]["rows"]["plain DER"]["per_seed"]["1"]
    assert fw["hns"] == pytest.approx(21.0 / 29.6)  # random 0.0, human 29.6
    assert S.pub.human_normalized("Krull", 2665.5) == pytest.approx(1.0)
    assert S.pub.human_normalized("BankHeist", 14.2) == pytest.approx(0.0)
    assert rr["plain DER"]["hns_mean"] == pytest.approx(
        ((250.0 - 11.5) + (200.0 - 11.5)) / 2 / (7845.0 - 11.5)
    )


def test_first_ten_episodes_figure(tables):
    _, _, games = tables
    plain = games["RoadRunner"]["rows"]["plain DER"]
    assert plain["per_seed"]["0"]["first10"] == pytest.approx(100.0)
    assert plain["per_seed"]["0"]["hns_first10"] == pytest.approx((100.0 - 11.5) / 7833.5)
    assert plain["per_seed"]["1"]["first10"] == pytest.approx(200.0)
    assert plain["first10_mean"] == pytest.approx(150.0)
    assert plain["mean_mean"] == pytest.approx(225.0)


def test_rows_read_the_right_policies_and_the_oracle_pick(tables):
    _, _, games = tables
    rr = games["RoadRunner"]["rows"]
    assert rr["best snapshot (oracle)"]["per_seed"]["0"]["policy"] == "member/1"
    assert rr["best snapshot (oracle)"]["per_seed"]["0"]["mean"] == pytest.approx(400.0)
    assert rr["best snapshot (oracle)"]["per_seed"]["1"]["policy"] == "member/0"
    assert rr["last snapshot"]["per_seed"]["0"]["policy"] == "member/2"
    assert rr["last snapshot"]["per_seed"]["0"]["mean"] == pytest.approx(350.0)
    paper = rr["SEERL, paper's protocol"]["per_seed"]
    assert paper["0"]["policy"] == "ensemble/majority_vote"  # not its default (999)
    assert paper["0"]["mean"] == pytest.approx(260.0)
    assert rr["SEERL as shipped"]["per_seed"]["1"]["mean"] == pytest.approx(150.0)
    assert games["RoadRunner"]["snapshots_match"] == {"0": True, "1": True}
    assert "SEERL, paper's protocol" not in games["Freeway"]["rows"]  # no seerl-paper run


def test_paired_win_counts(tables):
    _, _, games = tables
    shipped = S.paired(games, S.SHIPPED, S.PLAIN)
    # RoadRunner: 300 > 250, 150 < 200; Freeway: 22 > 20, 21 = 21
    assert (shipped["wins"], shipped["ties"], shipped["losses"], shipped["n"]) == (2, 1, 1, 4)
    assert shipped["rate"] == pytest.approx(2.5 / 4)
    paper = S.paired(games, S.PAPER, S.PLAIN)
    assert (paper["wins"], paper["n"]) == (2, 2)  # 260 > 250, 210 > 200


def test_improvement_and_verdicts(report):
    _, summary = report
    assert summary["improvement"]["SEERL as shipped"]["paired"]["wins"] == 2
    paper = summary["improvement"]["SEERL, paper's protocol"]
    assert paper["games"] == ["RoadRunner"] and paper["seeds"] == [0, 1]
    assert paper["ci95"] is not None and paper["ci95"][0] <= paper["p"] <= paper["ci95"][1]
    for row in ("SEERL as shipped", "SEERL, paper's protocol"):
        assert "establish anything" in summary["verdicts"][row]


def test_missing_runs_are_reported(tables):
    runs, ignored, _ = tables
    missing = S.missing_runs(runs)
    assert len(runs) == 10 and len(missing) == 45 - 10
    for name in (
        "RoadRunnerNoFrameskip-v4__rainbow__plain__seed2",
        "FreewayNoFrameskip-v4__rainbow__seerl-paper__seed0",
        "KrullNoFrameskip-v4__rainbow__plain__seed0",
    ):
        assert name in missing
    assert "PongNoFrameskip-v4__rainbow__plain__seed0.json" in ignored


def test_the_report_lists_the_missing_runs(report):
    base, summary = report
    assert len(summary["missing"]) == 35
    md = (base / "a" / "summary.md").read_text()
    assert "Missing (35)" in md and "KrullNoFrameskip-v4__rainbow__plain__seed0" in md
    assert (base / "a" / "profile.png").stat().st_size > 0


def test_two_invocations_give_identical_summary_json(report):
    base, _ = report
    a = (base / "a" / "summary.json").read_bytes()
    assert a == (base / "b" / "summary.json").read_bytes()
    assert (base / "a" / "summary.md").read_bytes() == (base / "b" / "summary.md").read_bytes()


def test_interactions_from_the_decision_record_and_the_run_records(tables, tmp_path):
    runs, _, _ = tables
    rows = {e["run"]: e for e in S.interactions(runs, {}, {})}
    seerl = rows[f"{RR}__rainbow__seerl__seed0"]
    assert seerl["decision_env_steps"] == 12_345
    assert seerl["measure_env_steps"] is None and seerl["beyond_T"] is None  # not in the JSON
    paper = rows[f"{RR}__rainbow__seerl-paper__seed0"]
    assert (paper["measure_env_steps"], paper["decision_env_steps"], paper["beyond_T"]) == (0, 0, 0)
    # the run records (--runs) give the snapshots' measurement steps and the decision's time
    run_dir = tmp_path / "runs" / seerl["run"]
    for cycle, steps in ((1, 1000), (2, 1500)):
        path = run_dir / "snapshots" / f"cycle-{cycle}" / "snapshot.json"
        path.parent.mkdir(parents=True)
        path.write_text(json.dumps({"cycle": cycle, "eval": {"env_steps": steps}}))
    (run_dir / "bundle").mkdir()
    (run_dir / "bundle" / "manifest.json").write_text(json.dumps({"decision": {"seconds": 3.5}}))
    with_runs = S.interactions(runs, S.run_records([tmp_path / "runs"]), {})
    entry = {e["run"]: e for e in with_runs}[seerl["run"]]
    assert (entry["measure_env_steps"], entry["measured_snapshots"]) == (2500, 2)
    assert entry["beyond_T"] == 2500 + 12_345 and entry["decision_seconds"] == 3.5
    # without --runs, a later summary keeps what the run records gave
    previous = tmp_path / "summary.json"
    previous.write_text(json.dumps({"interactions": with_runs}))
    kept = S.interactions(runs, {}, S.previous_interactions(previous))
    again = {e["run"]: e for e in kept}[seerl["run"]]
    assert (again["measure_env_steps"], again["decision_seconds"]) == (2500, 3.5)


def test_plain_runs_alone(fixture_dir, tmp_path):
    """While only plain runs are in, the report still builds and says what it cannot say."""
    results = tmp_path / "results"
    results.mkdir()
    for path in (fixture_dir / "results").glob("*__plain__*.json"):
        (results / path.name).write_bytes(path.read_bytes())
    summary = S.summarize(results, [], reps=REPS)
    assert set(summary["aggregate"]) == {"plain DER"}
    assert summary["aggregate"]["plain DER"]["games"] == ["RoadRunner", "Freeway"]
    assert "nothing can be said" in summary["verdicts"]["SEERL as shipped"]
    assert "DER's published score" in summary["verdicts"]["plain DER"]
    assert "| plain DER |" in S.markdown(summary)
