"""The shipped MuJoCo bundle (hopper-sac) drives a real Hopper-v5 in-process, every strategy."""

from __future__ import annotations

import numpy as np
import pytest

from clients.local import LocalEnsemble
from seerl.bundle import verify_bundle
from seerl.embedded import embedded_bundle
from seerl.envspec import make_env

pytest.importorskip("mujoco")  # the mujoco extra (scripts/setup.sh installs it)

MAX_BYTES = 5 * 2**20


def test_the_mujoco_bundle_is_small_and_verifies():
    path = embedded_bundle("hopper-sac")
    manifest = verify_bundle(path)
    assert manifest["env"]["id"] == "Hopper-v5"
    assert sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) <= MAX_BYTES


def test_every_strategy_steps_hopper_within_bounds():
    ensemble = LocalEnsemble(embedded_bundle("hopper-sac"))
    env = make_env(ensemble.bundle.manifest["env"])
    low, high = env.action_space.low, env.action_space.high
    try:
        for strategy in ensemble.strategies:
            obs, _ = env.reset(seed=3)
            for _ in range(20):
                result = ensemble.act(obs, strategy=strategy, return_members=True)
                action = np.asarray(result.action)
                assert action.shape == env.action_space.shape
                assert np.all(action >= low) and np.all(action <= high)
                assert result.member_actions.shape == (3, *env.action_space.shape)
                obs, _, terminated, truncated, _ = env.step(action)
                if terminated or truncated:
                    break
    finally:
        env.close()
    assert ensemble.strategies == [
        "average",
        "binning",
        "density",
        "elimination",
        "weighted_average",
    ]
