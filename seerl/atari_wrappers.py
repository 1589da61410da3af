"""The one Atari wrapper of the evaluation env that SB3 does not provide: each new life started
as training starts it (FIRE pressed where the game needs it).

Training ends an episode at every life loss (SB3's ``EpisodicLifeEnv``) and starts the next life
through SB3's ``FireResetEnv``, so a policy learns to play each life from a launched ball and may
never learn to press FIRE itself. The evaluation env plays whole games; in games that wait for
FIRE after a lost life (Breakout), a greedy policy that never fires would stall there until
ALE's frame limit. :class:`AfterLifeLoss` takes the steps the training chain takes between two
lives instead, so the same actions lead the emulator where they led it in training. Imported
only when an env spec names it (``seerl.envspec.WRAPPERS``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

NOOP, FIRE, SERVE = 0, 1, 2  # SB3's FireResetEnv presses FIRE, then action 2, on reset

# What training does between two lives: EpisodicLifeEnv's no-op step, then (games with FIRE)
# FireResetEnv's two.
AFTER_RESET = (FIRE, SERVE)


def needs_fire(env: gym.Env) -> bool:
    """Whether the game has FIRE: SB3's ``AtariWrapper`` adds ``FireResetEnv`` on this test (and
    that wrapper presses actions 1 and 2, which it checks are FIRE and a third action)."""
    ale_env: Any = env.unwrapped  # ale_py's AtariEnv
    meanings = ale_env.get_action_meanings()
    return "FIRE" in meanings and meanings[FIRE] == "FIRE" and len(meanings) >= 3


class AfterLifeLoss(gym.Wrapper):
    """After a step that loses a life (the game going on), take the steps training takes between
    two lives: a no-op, then FIRE and action 2 in games with FIRE (their rewards count; the
    observation is the last one's).

    Args:
        env: an Atari env at the agent's step (after frame skip), e.g. SB3's ``AtariWrapper``.
        on_reset: also press FIRE, then action 2, after ``reset`` (for a chain without SB3's
            ``FireResetEnv``, such as gymnasium's ``AtariPreprocessing``).
    """

    def __init__(self, env: gym.Env, *, on_reset: bool = False) -> None:
        super().__init__(env)
        self.fires = needs_fire(env)
        self.on_reset = on_reset
        self.between_lives = (NOOP, *AFTER_RESET) if self.fires else (NOOP,)
        self.lives = 0

    def _lives(self) -> int:
        ale_env: Any = self.env.unwrapped
        return int(ale_env.ale.lives())

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        if self.fires and self.on_reset:
            for action in AFTER_RESET:
                obs, _, terminated, truncated, info = self.env.step(action)
                if terminated or truncated:  # as FireResetEnv: start again
                    obs, info = self.env.reset(**kwargs)
        self.lives = self._lives()
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        lives = self._lives()
        # 0 < lives: as EpisodicLifeEnv (some games report 0 lives for a few frames before the end)
        if not (terminated or truncated) and 0 < lives < self.lives:
            total = float(reward)
            for extra in self.between_lives:
                obs, reward, terminated, truncated, info = self.env.step(extra)
                total += float(reward)
                if terminated or truncated:
                    break
            reward, lives = total, self._lives()
        self.lives = lives
        return obs, reward, terminated, truncated, info
