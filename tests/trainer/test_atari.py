"""Atari as RL Zoo trains it, and the evaluation env a bundle records.

Training: the spec's training chain is SB3's ``make_atari_env`` + ``VecFrameStack(4)`` (RL Zoo's
preset), observation for observation. Evaluation: whole games, unclipped returns, FIRE after each
lost life, the training chain's frames.
"""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3.common.env_util import make_atari_env
from stable_baselines3.common.vec_env import VecFrameStack, VecTransposeImage

from seerl.envspec import ALE_MAX_FRAMES, atari_spec, make_env, register_envs
from trainer.envs import build_vec_env

STEPS = 500  # steps of the fixed action sequence


def rl_zoo_env(env_id: str, *, n_envs: int, seed: int):
    """What RL Zoo trains on with its atari preset: make_atari_env (AtariWrapper's defaults) in a
    DummyVecEnv, VecFrameStack(4), and SB3's VecTransposeImage in front of the CNN."""
    register_envs()
    env_kwargs = {"frameskip": 1} if env_id.startswith("ALE/") else {}  # AtariWrapper skips 4
    venv = make_atari_env(env_id, n_envs=n_envs, seed=seed, env_kwargs=env_kwargs)
    return VecTransposeImage(VecFrameStack(venv, n_stack=4))


@pytest.mark.parametrize(
    ("env_id", "seed"),
    [
        ("BreakoutNoFrameskip-v4", 3),  # lives and FIRE: EpisodicLifeEnv and FireResetEnv
        ("ALE/Breakout-v5", 5),  # sticky actions (ALE's own, per frame)
        ("PongNoFrameskip-v4", 0),  # FIRE, no lives; rewards -1 and +1
    ],
)
def test_training_chain_is_make_atari_env_with_frame_stack(env_id: str, seed: int) -> None:
    n_envs = 2
    reference = rl_zoo_env(env_id, n_envs=n_envs, seed=seed)
    ours = build_vec_env(atari_spec(env_id), n_envs=n_envs, seed=seed, clip_reward=True)
    actions = np.random.default_rng(seed).integers(0, ours.action_space.n, size=(STEPS, n_envs))
    try:
        assert ours.observation_space == reference.observation_space  # Box(0, 255, (4, 84, 84))
        np.testing.assert_array_equal(ours.reset(), reference.reset())
        dones = games = rewards = 0
        for t in range(STEPS):
            obs, reward, done, infos = ours.step(actions[t])
            want_obs, want_reward, want_done, want_infos = reference.step(actions[t])
            np.testing.assert_array_equal(obs, want_obs, err_msg=f"step {t}")
            np.testing.assert_array_equal(reward, want_reward, err_msg=f"step {t}")
            np.testing.assert_array_equal(done, want_done, err_msg=f"step {t}")
            for got, want in zip(infos, want_infos, strict=True):
                if "terminal_observation" in want:
                    np.testing.assert_array_equal(
                        got["terminal_observation"], want["terminal_observation"]
                    )
                assert ("episode" in got) == ("episode" in want)
                if "episode" in want:  # the Monitor's whole game, unclipped
                    assert (got["episode"]["r"], got["episode"]["l"]) == (
                        want["episode"]["r"],
                        want["episode"]["l"],
                    )
                    games += 1
            dones, rewards = dones + int(done.sum()), rewards + int(np.abs(reward).sum())
    finally:
        ours.close()
        reference.close()
    assert rewards > 0  # the sequence scores (or concedes): rewards were compared
    if "Breakout" in env_id:  # life losses ended episodes, and some games ended too
        assert dones > games > 0


def _eval_and_training(env_id: str, seed: int):
    spec = atari_spec(env_id)
    evaluation = make_env(spec)
    training = build_vec_env(spec, n_envs=1, seed=seed, clip_reward=True)
    obs, _ = evaluation.reset(seed=seed)
    return evaluation, training, obs, training.reset()[0]


@pytest.mark.parametrize("env_id", ["PongNoFrameskip-v4", "ALE/Pong-v5", "ALE/Breakout-v5"])
def test_the_evaluation_env_starts_with_the_training_frames(env_id: str) -> None:
    evaluation, training, obs, train_obs = _eval_and_training(env_id, seed=7)
    try:
        assert evaluation.observation_space == training.observation_space
        np.testing.assert_array_equal(obs, train_obs)
        assert obs[:3].max() == 0 and obs[3].max() > 0  # zeros before the first frame
        for t in range(40):  # up to the first life loss, where training starts a new stack
            obs, *_ = evaluation.step(t % 4)
            train_obs, _, done, _ = training.step(np.array([t % 4]))
            if done[0]:
                break
            np.testing.assert_array_equal(obs, train_obs[0], err_msg=f"step {t}")
        assert t >= 20
    finally:
        evaluation.close()
        training.close()


@pytest.mark.parametrize(
    "env_id",
    [
        "BreakoutNoFrameskip-v4",  # FIRE after each lost life
        "MsPacmanNoFrameskip-v4",  # no FIRE; rewards of 10, 50, 200..: unclipped returns
    ],
)
def test_the_evaluation_env_plays_the_training_game_whole_and_unclipped(env_id: str) -> None:
    # Same actions, same emulator: between two lives the evaluation env takes the steps training
    # takes (EpisodicLifeEnv's no-op; FireResetEnv's FIRE and 2), so the newest frame matches at
    # every step; the stacks match until the first life loss (training starts a stack per life).
    evaluation, training, obs, train_obs = _eval_and_training(env_id, seed=11)
    lives = evaluation.unwrapped.ale.lives()
    actions = np.random.default_rng(11).integers(0, training.action_space.n, size=5_000)
    total, lives_lost, largest = 0.0, 0, 0.0
    try:
        for t, action in enumerate(actions):
            obs, reward, terminated, truncated, _ = evaluation.step(int(action))
            train_obs, train_reward, done, infos = training.step(np.array([action]))
            total += float(reward)
            largest = max(largest, float(reward))
            if terminated or truncated:
                break
            assert not done[0] or "episode" not in infos[0]  # training's game goes on too
            if done[0]:  # a life lost: an episode end in training only
                lives_lost += 1
                assert 0 < evaluation.unwrapped.ale.lives() == lives - lives_lost
                assert train_reward[0] == np.sign(float(reward))  # clipped in training
            np.testing.assert_array_equal(obs[-1], train_obs[0][-1], err_msg=f"step {t}")
            if not lives_lost:
                np.testing.assert_array_equal(obs, train_obs[0], err_msg=f"step {t}")
        else:
            pytest.fail("no game over in 5,000 steps")
        assert terminated and not truncated and evaluation.unwrapped.ale.lives() == 0
        assert lives_lost == lives - 1 and done[0] and infos[0]["episode"]["r"] == total
    finally:
        evaluation.close()
        training.close()
    assert total > 0
    if "MsPacman" in env_id:
        assert largest > 1  # a clipped return would not have matched the Monitor's


def _steps_to_game_over(env, action: int, limit: int) -> int | None:
    env.reset(seed=0)
    for t in range(1, limit + 1):
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            return t if terminated else None
    return None


@pytest.mark.parametrize("action", [0, 2])  # NOOP, RIGHT: never FIRE
def test_a_policy_that_never_fires_still_ends_its_breakout_game(action: int) -> None:
    spec = atari_spec("BreakoutNoFrameskip-v4")
    env = make_env(spec)
    try:
        steps = _steps_to_game_over(env, action, limit=2_000)
    finally:
        env.close()
    assert steps is not None and steps < 300, steps
    # Without FIRE after a lost life the ball is never served again: the game stalls.
    spec["wrappers"] = [w for w in spec["wrappers"] if w["name"] != "after_life_loss"]
    env = make_env(spec)
    try:
        assert _steps_to_game_over(env, action, limit=1_000) is None
        assert env.unwrapped.ale.lives() == 4
    finally:
        env.close()


def test_episodes_end_at_the_ale_frame_limit() -> None:
    spec = atari_spec("PongNoFrameskip-v4")
    assert spec["kwargs"]["max_num_frames_per_episode"] == ALE_MAX_FRAMES == 108_000
    env = make_env(spec)
    try:
        assert env.unwrapped.ale.getInt("max_num_frames_per_episode") == ALE_MAX_FRAMES
    finally:
        env.close()
    # The limit reaches the agent as a truncation through every wrapper (a small one here).
    env = make_env(atari_spec("PongNoFrameskip-v4", max_num_frames_per_episode=400))
    try:
        env.reset(seed=0)
        steps, terminated, truncated = 0, False, False
        while not (terminated or truncated) and steps < 101:
            _, _, terminated, truncated, _ = env.step(0)
            steps += 1
        assert truncated and not terminated and steps <= 100  # 400 frames, 4 per step
    finally:
        env.close()


def test_an_earlier_atari_spec_still_builds_its_frames_and_gets_fire() -> None:
    # What bundles recorded before SEERL used SB3's wrappers: gymnasium's AtariPreprocessing.
    legacy = {
        "id": "BreakoutNoFrameskip-v4",
        "kwargs": {"frameskip": 1},
        "wrappers": [
            {
                "name": "atari_preprocessing",
                "kwargs": {
                    "noop_max": 30,
                    "frame_skip": 4,
                    "screen_size": 84,
                    "terminal_on_life_loss": False,
                    "grayscale_obs": True,
                },
            },
            {"name": "frame_stack", "kwargs": {"stack_size": 4}},
        ],
    }
    env = make_env(legacy)
    try:
        obs, _ = env.reset(seed=0)
        assert obs.shape == (4, 84, 84) and obs.dtype == np.uint8
        assert (obs == obs[-1]).all()  # its stack starts with copies of the first frame
        steps = _steps_to_game_over(env, 0, limit=2_000)  # FIRE after reset and each life loss
        assert steps is not None and steps < 300, steps
    finally:
        env.close()
