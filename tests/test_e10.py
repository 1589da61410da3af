"""experiments/e10: the offline replay of auto's bandit on committed runs, and the fleet table."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.scripts import load_script

REPO = Path(__file__).resolve().parents[1]
E10 = REPO / "experiments" / "e10"
SEED31 = E10 / "results" / "LunarLander-v3__a2c__seerl__seed31.json"

simulate = load_script("experiments/e10/simulate.py", "e10_simulate")
rank_by = load_script("experiments/e10/rank_by.py", "e10_rank_by")


@pytest.fixture(scope="module")
def seed31() -> dict:
    return json.loads(SEED31.read_text())


def test_a_replay_serves_every_episode_and_names_the_winner_and_the_oracle(seed31):
    out = simulate.replay(seed31, "worst", episodes=300, clients=4, alpha=0.05, seed=0)
    assert (out["winner"], out["oracle"]) == ("snapshot 4", "snapshot 2")
    assert out["report_means"]["snapshot 2"] == pytest.approx(seed31["mean"]["member/2"])
    assert 0.0 <= out["share_on_oracle"]["200"] <= 1.0 and set(out["share_on_oracle"]) == {"200"}
    assert out["floor"] == pytest.approx(min(p.mean for _, p in simulate.decision_priors(
        seed31["decision"])))  # fmt: skip


def test_the_worst_floor_leaves_a_winner_near_zero_where_none_cannot(seed31):
    """E10's seed 31: the winner scores 9.6 and snapshot 2 63.4; without a floor the budget is
    about α·|μ̂₀| an episode and auto barely explores."""
    share = {
        rule: simulate.summarize_run(seed31, rule, episodes=1000, clients=4, alpha=0.05, repeats=3)[
            "share_on_oracle_median"
        ]["1000"]
        for rule in (None, "worst")
    }
    assert share[None] < 0.05 < share["worst"], share


def test_the_command_writes_its_rows(tmp_path):
    out = tmp_path / "sim.json"
    subprocess.run(
        [sys.executable, str(E10 / "simulate.py"), str(SEED31), "--episodes", "100",
         "--repeats", "2", "--out", str(out)],
        check=True, capture_output=True, cwd=REPO,
    )  # fmt: skip
    rows = json.loads(out.read_text())["rows"]
    assert [r["floor_rule"] for r in rows] == ["none", "worst"]
    assert all(r["repeats"] == 2 and r["run"] == "LunarLander-v3__a2c__seerl__seed31" for r in rows)


def test_the_tail_rule_picks_by_the_decision_episodes_and_judges_on_the_report_ones():
    doc = json.loads((E10 / "results" / "LunarLander-v3__a2c__seerl__seed32.json").read_text())
    row = rank_by.run_row(doc)
    candidates = doc["decision"]["candidates"]
    best_tail = max(candidates, key=lambda c: rank_by.cvar(c["returns"]))["name"]
    assert row["cvar10"]["winner"] == best_tail != row["mean"]["winner"] == doc["decision"][
        "winner"]["name"]  # fmt: skip
    report = doc["returns"][rank_by.candidate_label(best_tail, doc)]
    assert row["cvar10"]["report_cvar10"] == pytest.approx(
        sum(sorted(report)[:10]) / 10
    )  # the worst 10 of 100
    totals = rank_by.paired([row, row], "report_cvar10")
    assert totals["cvar10_better"] + totals["mean_better"] + totals["equal"] == 2
