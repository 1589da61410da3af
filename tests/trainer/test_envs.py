"""Env ids: every id ale-py registers is Atari and builds; unknown ids name the nearest one;
MuJoCo's warnings stay out of the working directory."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from seerl.envspec import atari_spec, make_env
from trainer.config import TrainRequest
from trainer.envs import default_env_spec, env_family
from trainer.training.train import resolve_config

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("env_id", ["PongNoFrameskip-v4", "Pong-v4", "ALE/Pong-v5"])
def test_ale_ids_are_the_atari_family_and_build(env_id: str) -> None:
    family = env_family(env_id)
    assert family == "atari"
    env = make_env(default_env_spec(env_id, family))
    try:
        obs, _ = env.reset(seed=0)
        assert obs.shape == (4, 84, 84) and obs.dtype == np.uint8
        obs, *_ = env.step(0)
        assert obs.shape == (4, 84, 84)
        # SB3's AtariWrapper skips 4 frames itself: the env's own frame skip must be off.
        assert env.unwrapped._frameskip == 1
    finally:
        env.close()


def test_atari_ids_get_the_atari_preset() -> None:
    config = resolve_config(TrainRequest("PongNoFrameskip-v4", "a2c", 1000, cycles=2, members=1))
    assert config.family == "atari" and config.policy == "CnnPolicy" and config.clip_reward
    assert [w["name"] for w in config.env["wrappers"]] == [
        "atari",
        "after_life_loss",
        "reshape_observation",
        "frame_stack",
    ]


def test_sticky_actions_follow_the_id() -> None:
    assert atari_spec("ALE/Pong-v5")["kwargs"] == {
        "frameskip": 1,
        "max_num_frames_per_episode": 108_000,
        "repeat_action_probability": 0.25,
    }
    # the id's own: 0
    assert atari_spec("PongNoFrameskip-v4")["kwargs"] == {
        "frameskip": 1,
        "max_num_frames_per_episode": 108_000,
    }
    for env_id, sticky in (("PongNoFrameskip-v4", 0.0), ("ALE/Pong-v5", 0.25)):
        env = make_env(atari_spec(env_id))
        try:
            assert env.unwrapped.ale.getFloat("repeat_action_probability") == sticky
        finally:
            env.close()


def test_a_client_process_builds_v4_ids_from_the_core_alone() -> None:
    # Clients rebuild envs with seerl.envspec only (no trainer import registering anything).
    code = (
        "from seerl.envspec import atari_spec, make_env; import sys;"
        "env = make_env(atari_spec('PongNoFrameskip-v4')); obs, _ = env.reset(seed=0);"
        "assert 'trainer' not in sys.modules; print(obs.shape)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "(4, 84, 84)"


@pytest.mark.parametrize(
    ("env_id", "suggestion"),
    [
        ("Pong-v5", "ALE/Pong-v5"),  # v5 ids live in the ALE namespace
        ("HalfCheetah-v9", "HalfCheetah-v5"),  # the newest version of the name
        ("pong-v4", "Pong-v4"),
        ("CartPol-v1", "CartPole-v1"),
    ],
)
def test_unknown_ids_suggest_the_nearest_registered_one(env_id: str, suggestion: str) -> None:
    with pytest.raises(ValueError) as err:
        env_family(env_id)
    assert str(err.value) == f"unknown env {env_id!r}; did you mean {suggestion!r}?"
    with pytest.raises(ValueError, match=f"did you mean {suggestion!r}"):
        make_env({"id": env_id})  # what clients rebuilding an env get


def test_mujoco_warnings_stay_out_of_stderr_and_the_working_directory(tmp_path: Path) -> None:
    code = (
        "from seerl.envspec import make_env, plain_spec;"
        "env = make_env(plain_spec('HalfCheetah-v5')); env.reset(seed=0); env.close()"
    )
    env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}
    out = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert "settotalmass" not in out.stderr and "WARNING" not in out.stderr
    assert list(tmp_path.iterdir()) == []  # no MUJOCO_LOG.TXT
