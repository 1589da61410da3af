"""A bundle of `seerl import` from one SB3 model trained behind VecNormalize, exported with
`seerl export`, answers in ONNX Runtime what SB3's ``predict(deterministic=True)`` answers on
the normalised observation: the statistics, the clipping (PPO's Gaussian mean) and the unscaling
(SAC's tanh) travel inside the graph."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from seerl.cli import main
from seerl.graph.onnx_policy import OnnxPolicy
from tests.trainer.sb3_models import CPU, env_observations, train_normalized_ppo


def train_normalized_sac(root: Path) -> tuple[Path, Path]:
    """SAC on Pendulum behind VecNormalize, a couple of hundred steps: (model.zip, stats .pkl)."""
    venv = VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")]), norm_reward=False)
    model = SAC(
        "MlpPolicy",
        venv,
        learning_starts=64,
        buffer_size=1000,
        batch_size=32,
        seed=8,
        policy_kwargs={"net_arch": [16, 16]},
        **CPU,
    )
    model.learn(160)
    root.mkdir(parents=True, exist_ok=True)
    model.save(root / "sac.zip")
    venv.save(root / "vecnormalize.pkl")
    venv.close()
    return root / "sac.zip", root / "vecnormalize.pkl"


def widen_ppo_actions(model_path: Path) -> Path:
    """The PPO model with its action layer scaled x300, saved by SB3 as another zip: a few hundred
    steps leave the Gaussian mean near 0, this one leaves [-2, 2], so ``predict`` clips."""
    model = PPO.load(model_path, device="cpu")
    with torch.no_grad():
        model.policy.action_net.weight.mul_(300.0)
        model.policy.action_net.bias.mul_(300.0)
    wide = model_path.with_name("wide.zip")
    model.save(wide)
    return wide


def observations(n: int) -> np.ndarray:
    """Observations of the env, and some far outside what it visits (the statistics clip them)."""
    seen = env_observations("Pendulum-v1", n)
    far = np.random.default_rng(0).uniform(-8.0, 8.0, size=(n // 4, 3)).astype(np.float32)
    return np.concatenate([seen, far])


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_exported_import_answers_as_sb3_predict(tmp_path, algo, capsys):
    if algo == "ppo":
        model_path, stats_path = train_normalized_ppo(tmp_path)
        model_path = widen_ppo_actions(model_path)
    else:
        model_path, stats_path = train_normalized_sac(tmp_path / "sac")
    bundle, graph = tmp_path / "bundle", tmp_path / "policy.onnx"
    argv = ["import", "Pendulum-v1", str(model_path), "--selector", "all", "--quiet"]
    assert main([*argv, "--vecnormalize", str(stats_path), "--out", str(bundle)]) == 0
    assert main(["export", str(bundle), "--onnx", str(graph)]) == 0
    capsys.readouterr()

    model = (PPO if algo == "ppo" else SAC).load(model_path, device="cpu")
    venv = DummyVecEnv([lambda: gym.make("Pendulum-v1")])
    stats = VecNormalize.load(str(stats_path), venv)
    obs = observations(64)
    expected, _ = model.predict(stats.normalize_obs(obs), deterministic=True)
    raw, _ = model.predict(obs, deterministic=True)
    assert not np.allclose(expected, raw, atol=1e-3)  # the statistics change the answers

    policy = OnnxPolicy.load(graph)
    got = policy.act_batch(obs)
    assert got.members == [0] and got.actions.shape == expected.shape == (80, 1)
    np.testing.assert_allclose(got.actions, expected, rtol=0, atol=1e-5)
    assert np.all(np.abs(got.actions) <= 2.0)  # in the env's units, inside its bounds
    if algo == "ppo":  # some means left the bounds: the clipping was exercised
        assert 0 < np.sum(np.abs(expected) == 2.0) < len(expected)
    venv.close()
