"""A small real image-observation env for the Atari-shaped tests (Nature CNN, uint8 frames)
without the cost of ALE's 84x84 frames and 3136-wide conv output."""

from __future__ import annotations

from typing import ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class BlockImageEnv(gym.Env):
    """(channels, 36, 36) uint8 frames: dim noise and one bright block in the left, middle or
    right third. Action k earns 1 when the block is in third k; a new block every step,
    episodes of ``horizon`` steps. 36 x 36 is the smallest input the Nature CNN accepts."""

    metadata: ClassVar[dict] = {"render_modes": []}

    def __init__(self, channels: int = 2, size: int = 36, horizon: int = 8) -> None:
        self.size, self.horizon = size, horizon
        self.observation_space = spaces.Box(0, 255, (channels, size, size), np.uint8)
        self.action_space = spaces.Discrete(3)
        self._third, self._t = 0, 0

    def _frame(self) -> np.ndarray:
        self._third = int(self.np_random.integers(3))
        frame = self.np_random.integers(0, 40, self.observation_space.shape, dtype=np.uint8)
        width = self.size // 3
        frame[:, 8:28, self._third * width : (self._third + 1) * width] = 255
        return frame

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._t = 0
        return self._frame(), {}

    def step(self, action):
        reward = float(int(action) == self._third)
        self._t += 1
        return self._frame(), reward, False, self._t >= self.horizon, {}
