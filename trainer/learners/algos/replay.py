"""Replay memories for the learners SB3 lacks, as subclasses of SB3's ``ReplayBuffer``.

- :class:`PrioritizedNStepReplayBuffer` (Rainbow, Hessel et al. 2018): proportional prioritized
  replay (Schaul et al. 2016) over a sum tree, with n-step returns computed at sampling time from
  the stored one-step transitions (as SB3's ``NStepReplayBuffer`` does).
- :class:`SegmentReplayBuffer` (ACER, Wang et al. 2017): the same storage plus the behaviour
  policy's probabilities mu(.|s_t), sampled as contiguous segments of ``k`` steps per env.

Both keep SB3's array layout ``(buffer_size, n_envs, ...)``, so the trainer's
``save_replay_buffer``/``load_replay_buffer`` (every array of length ``buffer_size``) save their
extra state too (``priorities``, ``behaviour_probs``); the sum tree is rebuilt from ``priorities``
when it is found out of date after such a load.

The math is in pure functions (:func:`n_step_targets`, :func:`importance_weights`) and the
:class:`SumTree`; the buffers only gather indices.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch
from stable_baselines3.common.buffers import ReplayBuffer


class SumTree:
    """Binary tree whose internal nodes hold the sum of their children (Schaul et al. 2016, B.2.1).

    Leaves live at ``[capacity, 2 capacity)`` with ``capacity`` a power of two, so the descent
    from the root visits leaves in index order. Values are float64.
    """

    def __init__(self, size: int) -> None:
        self.size = int(size)  # number of usable leaves
        self.capacity = 1 << max(0, (self.size - 1).bit_length())
        self.nodes = np.zeros(2 * self.capacity, dtype=np.float64)

    @property
    def total(self) -> float:
        return float(self.nodes[1])

    def leaves(self, indices: np.ndarray) -> np.ndarray:
        return self.nodes[self.capacity + np.asarray(indices)]

    def update(self, indices: np.ndarray, values: np.ndarray) -> None:
        """Set leaves ``indices`` to ``values`` and refresh their ancestors."""
        nodes = np.unique(np.asarray(indices, dtype=np.int64)) + self.capacity
        self.nodes[self.capacity + np.asarray(indices)] = values  # last write wins on duplicates
        while nodes[0] > 1:
            nodes = np.unique(nodes // 2)
            self.nodes[nodes] = self.nodes[2 * nodes] + self.nodes[2 * nodes + 1]

    def rebuild(self, values: np.ndarray) -> None:
        """Set every leaf (``values`` has ``size`` entries) and recompute all sums."""
        self.nodes[:] = 0.0
        self.nodes[self.capacity : self.capacity + self.size] = values
        for level in range(self.capacity.bit_length() - 1, 0, -1):
            lo, hi = 1 << (level - 1), 1 << level
            idx = np.arange(lo, hi)
            self.nodes[idx] = self.nodes[2 * idx] + self.nodes[2 * idx + 1]

    def find(self, prefix: np.ndarray) -> np.ndarray:
        """Leaf index i with sum(leaves[:i]) <= prefix < sum(leaves[:i + 1]), vectorised."""
        prefix = np.asarray(prefix, dtype=np.float64).copy()
        node = np.ones(prefix.shape, dtype=np.int64)
        while node[0] < self.capacity:
            left = 2 * node
            right = prefix >= self.nodes[left]
            prefix = np.where(right, prefix - self.nodes[left], prefix)
            node = left + right
        return np.minimum(node - self.capacity, self.size - 1)

    def sample(self, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        """Stratified proportional sampling: one leaf per equal slice of the total mass."""
        total = self.total
        bounds = np.linspace(0.0, total, batch_size + 1)
        prefix = rng.uniform(bounds[:-1], bounds[1:])
        return self.find(np.minimum(prefix, np.nextafter(total, 0.0)))


def importance_weights(probabilities: np.ndarray, n_stored: int, beta: float) -> np.ndarray:
    """PER correction w_i = (N P(i))^-beta, normalised by the batch maximum (Schaul et al. 2016,
    Sec. 3.4; the batch maximum as in Dopamine)."""
    weights = (n_stored * np.asarray(probabilities, dtype=np.float64)) ** (-beta)
    return weights / weights.max()


def n_step_targets(
    rewards: np.ndarray, terminated: np.ndarray, ended: np.ndarray, gamma: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n-step returns of (B, n) reward windows (Sutton 1988; Hessel et al. 2018, Eq. 2).

    ``terminated[b, k]``: s_{t+k+1} is terminal; ``ended[b, k]``: the window cannot continue past
    step k (terminal, truncated, or the newest stored step). The window stops at its first ended
    step ``k*`` (else n - 1).

    Returns ``R = sum_{k<=k*} gamma^k r_{t+k}``, the bootstrap discount
    ``gamma^(k*+1) (1 - terminated[k*])`` and ``k*``; the target is ``R + discount * Q(s_{t+k*+1})``.
    """
    rewards = np.asarray(rewards, dtype=np.float64)
    n = rewards.shape[1]
    stop = np.asarray(ended, dtype=bool) | np.asarray(terminated, dtype=bool)
    last = np.where(stop.any(axis=1), stop.argmax(axis=1), n - 1)  # k*, (B,)
    mask = np.arange(n)[None, :] <= last[:, None]
    returns = (rewards * gamma ** np.arange(n)[None, :] * mask).sum(axis=1)
    term = np.asarray(terminated, dtype=np.float64)[np.arange(len(last)), last]
    discounts = gamma ** (last + 1.0) * (1.0 - term)
    return returns, discounts, last


def cut_episodes(buffer: ReplayBuffer) -> None:
    """Mark the newest stored step of every env as truncated (done, not terminal).

    For a learner that resumes with fresh envs after its buffer was restored: the next stored
    step starts a new episode, so n-step windows and replayed segments must not run across.
    """
    if buffer.pos == 0 and not buffer.full:
        return
    newest = (buffer.pos - 1) % buffer.buffer_size
    open_steps = buffer.dones[newest] == 0
    buffer.timeouts[newest][open_steps] = 1.0
    buffer.dones[newest][open_steps] = 1.0


class PrioritizedSamples(NamedTuple):
    observations: torch.Tensor  # (B, *obs_shape)
    actions: torch.Tensor  # (B, 1)
    next_observations: torch.Tensor  # (B, *obs_shape): s_{t+k*+1}, the bootstrap state
    returns: torch.Tensor  # (B,) n-step return R
    discounts: torch.Tensor  # (B,) gamma^(k*+1) (1 - terminal)
    weights: torch.Tensor  # (B,) importance weights (all 1 when alpha = 0)
    indices: np.ndarray  # (B,) flat leaf indices t * n_envs + e, for update_priorities


class PrioritizedNStepReplayBuffer(ReplayBuffer):
    """Proportional PER over n-step transitions; ``alpha = 0`` gives uniform replay.

    ``priorities[t, e]`` holds p^alpha of transition (t, e) (saved with the buffer); new
    transitions get the largest priority seen so far (Schaul et al. 2016, Alg. 1).
    """

    def __init__(
        self,
        *args: Any,
        n_steps: int = 3,
        gamma: float = 0.99,
        alpha: float = 0.5,
        priority_eps: float = 1e-6,
        seed: int | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(*args, **kwargs)
        if self.optimize_memory_usage:
            raise ValueError("PrioritizedNStepReplayBuffer needs optimize_memory_usage=False")
        self.n_steps, self.gamma = int(n_steps), float(gamma)
        self.alpha, self.priority_eps = float(alpha), float(priority_eps)
        self.priorities = np.zeros((self.buffer_size, self.n_envs), dtype=np.float64)
        self.tree = SumTree(self.buffer_size * self.n_envs)
        self.max_priority = 1.0
        self.rng = np.random.default_rng(seed)

    def add(self, obs, next_obs, action, reward, done, infos) -> None:
        t = self.pos
        super().add(obs, next_obs, action, reward, done, infos)
        self.priorities[t] = self.max_priority**self.alpha
        leaves = t * self.n_envs + np.arange(self.n_envs)
        self._sync_tree()
        self.tree.update(leaves, self.priorities[t])

    def _stored(self) -> int:
        return self.buffer_size if self.full else self.pos

    def _sync_tree(self) -> None:
        """Rebuild the tree when ``priorities`` was filled from a saved buffer."""
        if self.tree.total == 0.0 and self.priorities.any():
            self.tree.rebuild(self.priorities.reshape(-1))
            alpha = self.alpha if self.alpha > 0 else 1.0
            self.max_priority = float(self.priorities.max() ** (1.0 / alpha))

    def sample(self, batch_size: int, env=None, beta: float = 0.4) -> PrioritizedSamples:
        self._sync_tree()
        leaves = self.tree.sample(batch_size, self.rng)
        t, e = np.divmod(leaves, self.n_envs)
        probs = self.tree.leaves(leaves) / self.tree.total
        weights = importance_weights(probs, self._stored() * self.n_envs, beta)

        newest = (self.pos - 1) % self.buffer_size
        offsets = np.arange(self.n_steps)[None, :]
        window = (t[:, None] + offsets) % self.buffer_size  # (B, n) time indices
        after_newest = offsets >= ((newest - t) % self.buffer_size)[:, None]
        terminal = self.dones[window, e[:, None]] * (1.0 - self.timeouts[window, e[:, None]])
        ended = (self.dones[window, e[:, None]] > 0) | after_newest
        rewards = self._normalize_reward(self.rewards[window, e[:, None]], env)
        returns, discounts, last = n_step_targets(rewards, terminal > 0, ended, self.gamma)

        last_t = (t + last) % self.buffer_size
        return PrioritizedSamples(
            observations=self.to_torch(self._normalize_obs(self.observations[t, e], env)),
            actions=self.to_torch(self.actions[t, e]).long(),
            next_observations=self.to_torch(
                self._normalize_obs(self.next_observations[last_t, e], env)
            ),
            returns=self.to_torch(returns.astype(np.float32)),
            discounts=self.to_torch(discounts.astype(np.float32)),
            weights=self.to_torch(weights.astype(np.float32)),
            indices=leaves,
        )

    def update_priorities(self, indices: np.ndarray, priorities: np.ndarray) -> None:
        """Set p_i = |error_i| + eps for the sampled leaves."""
        p = np.abs(np.asarray(priorities, dtype=np.float64)) + self.priority_eps
        self.max_priority = max(self.max_priority, float(p.max()))
        t, e = np.divmod(np.asarray(indices), self.n_envs)
        self.priorities[t, e] = p**self.alpha
        self.tree.update(indices, p**self.alpha)


class Segments(NamedTuple):
    """``n`` segments of ``k`` consecutive steps, time-major (ACER's replayed trajectories)."""

    observations: torch.Tensor  # (k, n, *obs_shape)
    next_observations: torch.Tensor  # (k, n, *obs_shape)
    actions: torch.Tensor  # (k, n) int64
    rewards: torch.Tensor  # (k, n)
    terminated: torch.Tensor  # (k, n) 1.0 where s_{t+1} is terminal
    ended: torch.Tensor  # (k, n) 1.0 where the episode stops after step t (terminal or truncated)
    behaviour_probs: torch.Tensor  # (k, n, n_actions) mu(.|s_t)


class SegmentReplayBuffer(ReplayBuffer):
    """SB3 storage plus mu(.|s_t), read back as contiguous per-env segments (Wang et al. 2017).

    The algorithm sets ``pending_probs`` (n_envs, n_actions) before each ``add`` (SB3's
    ``_store_transition`` has no slot for them).
    """

    def __init__(self, *args: Any, seed: int | None = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        n_actions = int(self.action_space.n)
        self.behaviour_probs = np.zeros((self.buffer_size, self.n_envs, n_actions), np.float32)
        self.pending_probs: np.ndarray | None = None
        self.rng = np.random.default_rng(seed)

    def add(self, obs, next_obs, action, reward, done, infos) -> None:
        if self.pending_probs is None:
            raise RuntimeError("SegmentReplayBuffer.add needs pending_probs (the behaviour policy)")
        self.behaviour_probs[self.pos] = self.pending_probs
        self.pending_probs = None
        super().add(obs, next_obs, action, reward, done, infos)

    def _segments(self, starts: np.ndarray, envs: np.ndarray, k: int, env=None) -> Segments:
        t = (starts[None, :] + np.arange(k)[:, None]) % self.buffer_size  # (k, n)
        e = envs[None, :]
        dones = self.dones[t, e]
        return Segments(
            observations=self.to_torch(self._normalize_obs(self.observations[t, e], env)),
            next_observations=self.to_torch(self._normalize_obs(self.next_observations[t, e], env)),
            actions=self.to_torch(self.actions[t, e, 0]).long(),
            rewards=self.to_torch(self._normalize_reward(self.rewards[t, e], env)),
            terminated=self.to_torch(dones * (1.0 - self.timeouts[t, e])),
            ended=self.to_torch(dones),
            behaviour_probs=self.to_torch(self.behaviour_probs[t, e]),
        )

    def latest(self, k: int, env=None) -> Segments:
        """The last ``k`` steps of every env (the on-policy update's data)."""
        start = (self.pos - k) % self.buffer_size
        envs = np.arange(self.n_envs)
        return self._segments(np.full(self.n_envs, start), envs, k, env)

    def sample(self, k: int, n_segments: int, env=None) -> Segments:
        """``n_segments`` random segments of ``k`` steps that do not cross the write position."""
        stored = self.buffer_size if self.full else self.pos
        if stored < k:
            raise ValueError(f"replay holds {stored} steps per env, fewer than a segment of {k}")
        oldest = self.pos if self.full else 0
        starts = (oldest + self.rng.integers(0, stored - k + 1, n_segments)) % self.buffer_size
        envs = self.rng.integers(0, self.n_envs, n_segments)
        return self._segments(starts, envs, k, env)
