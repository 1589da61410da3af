"""The loop of independent members shared by B1 (``independent``) and B2 (``mixed``): what each
member's snapshot record keeps, and which members keep their replay buffer, on tiny CartPole runs.

Both record the rate each member's learner ended at (a linear-decay preset ends at 0, not at its
alpha_0).
"""

from __future__ import annotations

import pytest

from tests.trainer.helpers import tiny_config
from trainer.config import TrainRequest
from trainer.seeds import member_seeds, mixed_member_seeds
from trainer.snapshots.store import REPLAY, list_snapshots, load_snapshot_model, snapshot_dir
from trainer.training.mixed import member_config
from trainer.training.train import resolve_config, train

B1_KEYS = ["index", "cycle", "step", "train_return", "lr", "baseline", "seed", "eval"]
ROWS = [(0, 1, 64), (1, 2, 128), (2, 3, 192)]  # (index, cycle, step): 3 members of 64 env steps
B2_KEYS = ["index", "cycle", "step", "train_return", "lr", "baseline", "algo", "seed", "eval"]


def optimizer_rate(run_dir, cycle: int) -> float:
    model = load_snapshot_model(run_dir, cycle)[0]
    return float(model.policy.optimizer.param_groups[0]["lr"])


def test_b1_records(tmp_path):
    """Member k: index k - 1, cycle k, the run's env step at its end, its spawned seed, and the
    rate its learner ended at (a linear decay ends at 0)."""
    config = tiny_config(
        "a2c", 192, 3, baseline="independent", seed=5, settings={"lr_schedule": "linear"}
    )
    run_dir = tmp_path / "run"
    train(config, run_dir)
    records = list_snapshots(run_dir)
    assert [list(r) for r in records] == [B1_KEYS] * 3
    assert [(r["index"], r["cycle"], r["step"]) for r in records] == ROWS
    assert [r["seed"] for r in records] == member_seeds(5, 3)
    assert [r["baseline"] for r in records] == ["independent"] * 3
    assert [r["lr"] for r in records] == [optimizer_rate(run_dir, k) for k in (1, 2, 3)]
    assert [r["lr"] for r in records] == [0.0] * 3


def test_b1_members_keep_no_replay_buffer(tmp_path):
    """A finished member never resumes (the next member is a new learner): no buffer on disk."""
    run_dir = tmp_path / "run"
    kept: list[bool] = []

    def on_snapshot(record: dict) -> None:
        kept.append((snapshot_dir(run_dir, record["cycle"]) / REPLAY).is_file())

    train(tiny_config("dqn", 200, 2, baseline="independent"), run_dir, on_snapshot=on_snapshot)
    assert kept == [False, False]


def test_b2_records(tmp_path):
    """Member k: index k - 1, cycle k, the run's env step at its end, its learner, its spawned
    seed (B2's own branch), and the rate its learner ended at (0 where the preset decays linearly)."""
    settings = {
        "policy_kwargs": {"net_arch": [16, 16]},
        "reservoir_size": 50,
        "a2c": {"n_steps": 32, "lr_schedule": "linear"},
        "acktr": {"n_steps": 32},
    }
    config = resolve_config(TrainRequest(
        "CartPole-v1", "mixed", 192, baseline="mixed", algos="a2c:2,acktr:1", seed=3,
        n_envs=1, settings=settings, progress_bar=False,
    ))  # fmt: skip
    run_dir = tmp_path / "run"
    train(config, run_dir)
    records = list_snapshots(run_dir)
    assert [list(r) for r in records] == [B2_KEYS] * 3
    assert [(r["index"], r["cycle"], r["step"]) for r in records] == ROWS
    assert [r["algo"] for r in records] == ["a2c", "a2c", "acktr"]
    assert [r["seed"] for r in records] == mixed_member_seeds(3, 3)  # never B1's
    assert [r["baseline"] for r in records] == ["mixed"] * 3
    preset = [member_config(config, k).alpha0 for k in (1, 2, 3)]
    assert preset[0] == pytest.approx(7e-4) and preset[2] == pytest.approx(0.25)
    assert [r["lr"] for r in records] == [optimizer_rate(run_dir, k) for k in (1, 2, 3)]
    assert records[0]["lr"] == records[1]["lr"] == 0.0  # a2c's linear preset decayed to 0
