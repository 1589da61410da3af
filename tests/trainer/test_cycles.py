"""Snapshots at cycle ends, Eq. 1 on every optimizer, TRPO's trust region, B1, B3's ablation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tests.trainer.helpers import read_progress, tiny_config
from trainer.schedule import cycle_length, cyclic_cosine_lr
from trainer.snapshots.store import list_snapshots, load_snapshot_model
from trainer.training.perturbation import GradientPerturbation, learner_optimizers
from trainer.training.train import train


def expected_steps(total: int, cycles: int, rollout: int) -> list[int]:
    """First update boundary at or after each cycle end (rollout = env steps between updates)."""
    c = cycle_length(total, cycles)
    ends = [i * c for i in range(1, cycles)] + [total]
    return [rollout * math.ceil(e / rollout) for e in ends]


@pytest.mark.parametrize(
    ("algo", "total", "cycles", "n_envs", "n_steps"),
    [
        ("a2c", 640, 4, 1, 32),  # rollout divides the cycle: exactly i * c
        ("a2c", 600, 3, 2, 16),  # rollout 32 does not divide c = 200: first boundary after
        ("a2c", 500, 5, 4, 5),  # n_envs 4 x n_steps 5 = 20 divides c = 100
        ("dqn", 300, 3, 2, 4),  # off-policy: train_freq 4 x 2 envs
    ],
)
def test_snapshot_count_and_steps(tmp_path, algo, total, cycles, n_envs, n_steps):
    key = "n_steps" if algo == "a2c" else "train_freq"
    config = tiny_config(algo, total, cycles, n_envs=n_envs, settings={key: n_steps})
    train(config, tmp_path / "run")
    records = list_snapshots(tmp_path / "run")
    assert [r["cycle"] for r in records] == list(range(1, cycles + 1))
    assert [r["index"] for r in records] == list(range(cycles))
    assert [r["step"] for r in records] == expected_steps(total, cycles, n_steps * n_envs)
    c = cycle_length(total, cycles)
    for r in records[:-1]:  # each cycle's last update ran at the cycle's minimum rate
        model, _ = load_snapshot_model(tmp_path / "run", r["cycle"])
        lr = model.policy.optimizer.param_groups[0]["lr"]
        assert lr == pytest.approx(
            cyclic_cosine_lr(r["cycle"] * c, alpha0=config.alpha0, total=total, cycles=cycles)
        )


def test_progress_csv_lr_follows_eq1(tmp_path):
    total, cycles = 640, 4
    config = tiny_config("a2c", total, cycles, settings={"n_steps": 8})  # 20 updates a cycle
    train(config, tmp_path / "run")
    rows = read_progress(tmp_path / "run")
    assert {"time/total_timesteps", "train/learning_rate", "rollout/ep_rew_mean"} <= set(rows[0])
    steps = [int(float(r["time/total_timesteps"])) for r in rows]
    assert steps == sorted(steps) and steps[-1] == total
    c = cycle_length(total, cycles)
    for i in range(cycles):  # at least 10 rows per cycle
        assert sum(i * c < s <= (i + 1) * c for s in steps) >= 10
    for row, t in zip(rows, steps, strict=True):
        assert float(row["train/learning_rate"]) == pytest.approx(
            cyclic_cosine_lr(t, alpha0=config.alpha0, total=total, cycles=cycles)
        )


def test_every_sac_optimizer_follows_eq1(tmp_path):
    total, cycles = 240, 3
    config = tiny_config("sac", total, cycles, settings={"learning_starts": 30})
    train(config, tmp_path / "run")
    for r in list_snapshots(tmp_path / "run"):
        model, _ = load_snapshot_model(tmp_path / "run", r["cycle"])
        optimizers = learner_optimizers(model)
        assert len(optimizers) == 3  # actor, critic, entropy coefficient
        want = cyclic_cosine_lr(r["step"], alpha0=config.alpha0, total=total, cycles=cycles)
        for opt in optimizers:
            for group in opt.param_groups:
                assert group["lr"] == pytest.approx(want)
    rows = [r for r in read_progress(tmp_path / "run") if r["train/learning_rate"]]
    for row in rows:
        t = int(float(row["time/total_timesteps"]))
        if t > config.hyperparameters["learning_starts"]:
            assert float(row["train/learning_rate"]) == pytest.approx(
                cyclic_cosine_lr(t, alpha0=config.alpha0, total=total, cycles=cycles)
            )


def test_trpo_cycles_target_kl(tmp_path):
    config = tiny_config("trpo", 320, 4, settings={"n_steps": 16, "batch_size": 16})
    train(config, tmp_path / "run")
    c = cycle_length(320, 4)
    for r in list_snapshots(tmp_path / "run"):
        model, _ = load_snapshot_model(tmp_path / "run", r["cycle"])
        shape = cyclic_cosine_lr(r["cycle"] * c, alpha0=1.0, total=320, cycles=4)
        assert model.target_kl == pytest.approx(0.01 * shape)


def test_gradient_noise_replaces_gradients_with_same_norm():
    class Policy(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.layer = torch.nn.Linear(3, 2)
            self.optimizer = torch.optim.SGD(self.layer.parameters(), lr=1.0)

    class Model:
        policy = Policy()

    model = Model()
    perturbation = GradientPerturbation(model, updates=1)
    perturbation.arm()
    for expect_random in (True, False):
        before = model.policy.layer.weight.detach().clone()
        model.policy.optimizer.zero_grad()
        model.policy.layer(torch.ones(1, 3)).sum().backward()
        grad = model.policy.layer.weight.grad.clone()
        model.policy.optimizer.step()
        applied = before - model.policy.layer.weight.detach()  # SGD lr 1: the gradient used
        assert float(applied.norm()) == pytest.approx(float(grad.norm()), rel=1e-5)
        assert torch.allclose(applied, grad) is (not expect_random)
    assert perturbation.perturbed == 1


def test_gradient_noise_ablation_perturbs_each_cycle_start(tmp_path):
    """``cyclic-gradient-noise``: Eq. 1 unchanged, the first updates of every cycle random."""
    total, cycles = 640, 4
    settings = {"n_steps": 8, "perturb_updates": 3}  # 20 updates a cycle, the first 3 random
    config = tiny_config("a2c", total, cycles, baseline="cyclic-gradient-noise", settings=settings)
    train(config, tmp_path / "run")
    records = list_snapshots(tmp_path / "run")
    assert [r["step"] for r in records] == expected_steps(total, cycles, 8)
    assert [r["noisy_updates"] for r in records] == [3] * cycles
    for row in read_progress(tmp_path / "run"):
        t = int(float(row["time/total_timesteps"]))
        assert float(row["train/learning_rate"]) == pytest.approx(
            cyclic_cosine_lr(t, alpha0=config.alpha0, total=total, cycles=cycles)
        )
    # Same seed without the noise: SEERL's run, whose members the random gradients moved away from.
    plain = tiny_config("a2c", total, cycles, settings=settings)
    train(plain, tmp_path / "seerl")
    for r in records:
        noisy = load_snapshot_model(tmp_path / "run", r["cycle"])[0].policy.action_net.weight
        clean = load_snapshot_model(tmp_path / "seerl", r["cycle"])[0].policy.action_net.weight
        assert not torch.allclose(noisy, clean)


def test_b1_independent_runs(tmp_path):
    config = tiny_config("a2c", 640, 4, baseline="independent")
    train(config, tmp_path / "run")
    records = list_snapshots(tmp_path / "run")
    assert [r["step"] for r in records] == [160, 320, 480, 640]
    weights = [
        load_snapshot_model(tmp_path / "run", r["cycle"])[0].policy.action_net.weight.detach()
        for r in records
    ]
    assert not torch.allclose(weights[0], weights[1])
    lrs = [float(r["train/learning_rate"]) for r in read_progress(tmp_path / "run")]
    assert lrs == pytest.approx([config.alpha0] * len(lrs))  # the usual constant rate
    steps = [int(float(r["time/total_timesteps"])) for r in read_progress(tmp_path / "run")]
    assert steps == sorted(steps) and np.max(steps) == 640
