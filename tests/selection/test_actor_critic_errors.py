"""Eq. 6-7 for SAC and TD3 on tiny real runs: L' = -log pi(a|s) A(s, a) + C_v V_loss by hand from
the snapshot's own networks; the advantage does not grow with |Q| (the training actor loss does)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from trainer.learners.error_formulas import (
    ACTOR_CRITIC_C_V,
    SAC_VALUE_SAMPLES,
    normalize_observations,
    normalize_rewards,
    sac_standard_normals,
)
from trainer.learners.error_terms import evaluate_snapshot
from trainer.learners.record import exploration_sigma
from trainer.learners.registry import export_policy
from trainer.snapshots.store import list_snapshots, load_snapshot_model, load_transitions
from trainer.types import Transitions

TD3_SIGMA = 0.3  # not SB3's or the bundle's 0.1 default


@pytest.fixture(scope="module")
def sac_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from tests.trainer.helpers import tiny_config
    from trainer.training.train import train

    run_dir = tmp_path_factory.mktemp("runs") / "sac"
    train(tiny_config("sac", timesteps=300, cycles=2, members=1), run_dir)
    return run_dir


@pytest.fixture(scope="module")
def td3_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """n_envs = 2: SB3 wraps the configured noise in a VectorizedActionNoise."""
    from tests.trainer.helpers import tiny_config
    from trainer.training.train import train

    run_dir = tmp_path_factory.mktemp("runs") / "td3"
    config = tiny_config("td3", timesteps=300, cycles=2, members=1, n_envs=2,
                         settings={"action_noise_sigma": TD3_SIGMA})  # fmt: skip
    train(config, run_dir)
    return run_dir


def last_snapshot(run_dir: Path, n: int = 6):
    """(model, normalisation, the first n logged transitions) of the run's last snapshot."""
    model, norm = load_snapshot_model(run_dir, int(list_snapshots(run_dir)[-1]["cycle"]))
    tr = load_transitions(run_dir)
    picked = Transitions(*(np.asarray(x)[:n] for x in tr))
    return model, norm, picked


def forward(module: torch.nn.Module, *inputs: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        x = torch.cat([torch.as_tensor(v, dtype=torch.float32) for v in inputs], dim=-1)
        return module(x).numpy().astype(np.float64)


def critics(critic, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """Q_j(s, a) of every critic network: (n_critics, K). Flatten features: the obs itself."""
    return np.stack([forward(q, obs, actions)[:, 0] for q in critic.q_networks])


def scaled(model, actions: np.ndarray) -> np.ndarray:
    low, high = model.action_space.low, model.action_space.high
    return np.clip(2.0 * (actions - low) / (high - low) - 1.0, -1.0, 1.0)


def gaussian_log_density(x: np.ndarray, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    z = (x - mean) / std
    return (-0.5 * z**2 - np.log(std) - 0.5 * math.log(2 * math.pi)).sum(axis=-1)


def sac_by_hand(model, norm, tr: Transitions, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(L', pi_loss) of SAC from its modules, with the formula of the trainer's docstring."""
    actor, gamma = model.actor, model.gamma
    alpha = float(torch.exp(model.log_ent_coef.detach()))
    obs = normalize_observations(tr.obs, norm).astype(np.float32)
    next_obs = normalize_observations(tr.next_obs, norm).astype(np.float32)
    rewards = normalize_rewards(tr.rewards, norm).astype(np.float64)

    def params(o: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        latent = forward(actor.latent_pi, o)
        log_std = np.clip(forward(actor.log_std, latent), -20.0, 2.0)  # SB3's LOG_STD bounds
        return forward(actor.mu, latent), np.exp(log_std)

    def log_pi(u: np.ndarray, a: np.ndarray, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
        return gaussian_log_density(u, mean, std) - np.log(1.0 - a**2 + 1e-6).sum(axis=-1)

    def soft_value(critic, o: np.ndarray, eps: np.ndarray) -> np.ndarray:
        mean, std = params(o)
        values = []
        for e in eps.astype(np.float64):  # one sampled action per state at a time
            u = mean + std * e
            a = np.tanh(u)
            values.append(critics(critic, o, a).min(axis=0) - alpha * log_pi(u, a, mean, std))
        return np.mean(values, axis=0)

    k, d = tr.actions.shape
    eps_s, eps_next = (e.numpy() for e in sac_standard_normals(seed, SAC_VALUE_SAMPLES, k, d))
    a = scaled(model, tr.actions.astype(np.float64))
    q = critics(model.critic, obs, a)
    advantage = q.min(axis=0) - soft_value(model.critic, obs, eps_s)
    target = rewards + gamma * (1 - tr.dones) * soft_value(model.critic_target, next_obs, eps_next)
    v_loss = target - q.mean(axis=0)
    mean, std = params(obs)
    u = np.arctanh(np.clip(a, -1 + np.finfo(np.float32).eps, 1 - np.finfo(np.float32).eps))
    pi_loss = -log_pi(u, a, mean, std) * advantage
    return pi_loss + ACTOR_CRITIC_C_V * v_loss, pi_loss


def td3_by_hand(model, norm, tr: Transitions, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    gamma = model.gamma
    obs = normalize_observations(tr.obs, norm).astype(np.float32)
    next_obs = normalize_observations(tr.next_obs, norm).astype(np.float32)
    rewards = normalize_rewards(tr.rewards, norm).astype(np.float64)
    mu = forward(model.actor.mu, obs)  # the actor ends in tanh: [-1, 1]
    a = scaled(model, tr.actions.astype(np.float64))
    q = critics(model.critic, obs, a)
    advantage = q[0] - critics(model.critic, obs, mu)[0]
    next_q = critics(model.critic_target, next_obs, forward(model.actor_target.mu, next_obs))
    target = rewards + gamma * (1 - tr.dones) * next_q.min(axis=0)
    pi_loss = -gaussian_log_density(a, mu, np.full_like(mu, sigma)) * advantage
    return pi_loss + ACTOR_CRITIC_C_V * (target - q.mean(axis=0)), pi_loss


def shift_critics(model, c: float) -> None:
    """Add c to every critic's output (online and target): Q -> Q + c for every (s, a)."""
    with torch.no_grad():
        for critic in (model.critic, model.critic_target):
            for q in critic.q_networks:
                q[-1].bias += c


def test_sac_error_by_hand(sac_run: Path) -> None:
    model, norm, tr = last_snapshot(sac_run)
    ev = evaluate_snapshot(model, "sac", tr, norm, seed=3)
    errors, pi_loss = sac_by_hand(model, norm, tr, seed=3)
    np.testing.assert_allclose(ev.pi_loss, pi_loss, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(ev.errors, errors, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(ev.errors, ev.pi_loss + ev.v_loss, rtol=1e-6, atol=1e-6)


def test_td3_error_by_hand_with_the_configured_sigma(td3_run: Path) -> None:
    model, norm, tr = last_snapshot(td3_run)
    ev = evaluate_snapshot(model, "td3", tr, norm)
    errors, pi_loss = td3_by_hand(model, norm, tr, TD3_SIGMA)
    np.testing.assert_allclose(ev.pi_loss, pi_loss, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(ev.errors, errors, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_the_policy_term_does_not_grow_with_q(algo: str, sac_run: Path, td3_run: Path) -> None:
    """Shifting every Q by c leaves A = Q(s,a) - V(s) and so pi_loss unchanged, and moves L' by
    exactly C_v (gamma (1 - done) - 1) c (the TD error's shift). The training actor loss
    (alpha log pi - Q, or -Q) would move by -c: |L'| would track |Q|."""
    model, norm, tr = last_snapshot(sac_run if algo == "sac" else td3_run, n=64)
    before = evaluate_snapshot(model, algo, tr, norm)
    c = 50.0
    shift_critics(model, c)
    after = evaluate_snapshot(model, algo, tr, norm)
    np.testing.assert_allclose(after.pi_loss, before.pi_loss, rtol=1e-3, atol=2e-2)
    expected_shift = ACTOR_CRITIC_C_V * (model.gamma * (1 - tr.dones) - 1.0) * c
    np.testing.assert_allclose(after.errors - before.errors, expected_shift, rtol=1e-3, atol=2e-2)
    np.testing.assert_allclose(after.v_loss - before.v_loss, expected_shift, rtol=1e-3, atol=2e-2)


def test_td3_sigma_agrees_between_bundle_and_selection(td3_run: Path, tmp_path: Path) -> None:
    """n_envs = 2 wraps the noise (VectorizedActionNoise); the bundle's head, the KL's Gaussian and
    log pi all use the configured sigma."""
    from stable_baselines3.common.noise import VectorizedActionNoise

    from trainer.selection.select import select_and_export

    model, norm, tr = last_snapshot(td3_run)
    assert isinstance(model.action_noise, VectorizedActionNoise)
    assert exploration_sigma(model) == pytest.approx(TD3_SIGMA)
    spec, _ = export_policy(model, "td3")
    assert spec["head"]["exploration_sigma"] == pytest.approx(TD3_SIGMA)
    ev = evaluate_snapshot(model, "td3", tr, norm)
    np.testing.assert_allclose(np.exp(ev.distribution.log_std), TD3_SIGMA, rtol=1e-12)
    bundle = select_and_export(td3_run, members=1, out_dir=tmp_path / "b", progress=False)
    manifest = json.loads((bundle / "manifest.json").read_text())
    assert manifest["policy"]["head"]["exploration_sigma"] == pytest.approx(TD3_SIGMA)
