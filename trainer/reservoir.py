"""A uniform sample of K transitions over the whole run: reservoir sampling.

Every transition seen so far is in the sample with probability K / n. Once the sample is full it
uses Li's Algorithm L (1994), which draws how many items to skip before the next replacement, so
an env step that replaces nothing costs one comparison (Algorithm R draws a random number per
item: ~15 µs per 8-env step here, 2 % of an A2C CartPole run). The sample, the counters and the
generator state are saved together (``.npz``, no pickle), so a resumed run keeps sampling
uniformly over all of its steps.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from trainer.types import Transitions

FIELDS = ("obs", "actions", "rewards", "next_obs", "dones")


class Reservoir:
    """Reservoir sampling over (s, a, r, s', done), offered one env step (all envs) at a time."""

    def __init__(self, capacity: int, seed: int) -> None:
        if capacity < 1:
            raise ValueError(f"the reservoir needs capacity >= 1, got {capacity}")
        self.capacity = int(capacity)  # K
        self.seen = 0  # n, transitions offered so far
        self.rng = np.random.default_rng(seed)
        self.arrays: dict[str, np.ndarray] | None = None  # allocated at the first transition
        # Algorithm L state once full: W, and the 0-based stream index of the next replacement.
        self.w = 0.0
        self.next_accept = -1

    def _draw_w(self) -> float:
        return math.exp(math.log(1.0 - self.rng.random()) / self.capacity)  # U in (0, 1]

    def _skip(self) -> int:
        # Items passed over before the next replacement: floor(log U / log(1 - W)).
        return math.floor(math.log(1.0 - self.rng.random()) / math.log1p(-self.w))

    def __len__(self) -> int:
        return min(self.seen, self.capacity)

    def _allocate(self, batch: dict[str, np.ndarray]) -> None:
        self.arrays = {
            k: np.zeros((self.capacity, *v.shape[1:]), dtype=v.dtype) for k, v in batch.items()
        }

    def add(self, obs, actions, rewards, next_obs, dones) -> None:
        """Offer one env step of every env: arrays with a leading (n_envs,) axis."""
        n = len(rewards)
        start, stop = self.seen, self.seen + n
        self.seen = stop
        if start >= self.capacity and stop <= self.next_accept:
            return  # the common case once full: nothing replaced, nothing to copy
        positions: list[int] = []  # rows of this step that enter the sample, in stream order
        slots: list[int] = []
        for i in range(start, min(stop, self.capacity)):  # still filling: keep everything
            positions.append(i - start)
            slots.append(i)
            if i == self.capacity - 1:  # just filled: start Algorithm L
                self.w = self._draw_w()
                self.next_accept = i + self._skip() + 1
        while self.capacity <= self.next_accept < stop:
            positions.append(self.next_accept - start)
            slots.append(int(self.rng.integers(self.capacity)))
            self.w *= self._draw_w()
            self.next_accept += self._skip() + 1
        if not positions:
            return
        batch = {
            "obs": obs,
            "actions": actions,
            "rewards": np.asarray(rewards, dtype=np.float32),
            "next_obs": next_obs,
            "dones": np.asarray(dones, dtype=np.float32),
        }
        batch = {k: np.asarray(v) for k, v in batch.items()}
        if self.arrays is None:
            self._allocate(batch)
        rows, where = np.asarray(positions), np.asarray(slots)
        for key, values in batch.items():
            # Later items overwrite earlier ones in the same slot, as in the sequential algorithm.
            self.arrays[key][where] = values[rows]  # type: ignore[index]

    def transitions(self) -> Transitions:
        """The current sample (fewer than K rows until K transitions were seen)."""
        if self.arrays is None:
            raise ValueError("the reservoir is empty: no transition was recorded")
        k = len(self)
        return Transitions(*(self.arrays[f][:k] for f in FIELDS))

    def save(self, path: Path) -> None:
        """Write sample, counter and generator state to ``path`` (.npz) atomically."""
        path = Path(path)
        tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
        data = {f: a[: len(self)] for f, a in (self.arrays or {}).items()}
        state = json.dumps(self.rng.bit_generator.state)
        with open(tmp, "wb") as fh:
            np.savez(
                fh,
                seen=np.int64(self.seen),
                capacity=np.int64(self.capacity),
                w=np.float64(self.w),
                next_accept=np.int64(self.next_accept),
                rng_state=np.array(state),
                **data,
            )
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: Path) -> Reservoir:
        with np.load(path, allow_pickle=False) as data:
            res = cls(int(data["capacity"]), seed=0)
            res.seen = int(data["seen"])
            if "next_accept" in data:
                res.w, res.next_accept = float(data["w"]), int(data["next_accept"])
            elif res.seen >= res.capacity:  # saved by Algorithm R: start L from here
                res.w = res._draw_w()
                res.next_accept = res.seen + res._skip()
            res.rng.bit_generator.state = json.loads(str(data["rng_state"]))
            if "obs" in data:
                filled = {f: data[f] for f in FIELDS}
                res._allocate({k: v[:1] if len(v) else v for k, v in filled.items()})
                for k, v in filled.items():
                    res.arrays[k][: len(v)] = v  # type: ignore[index]
        return res


def load_transitions_file(path: Path) -> Transitions:
    """The sample saved by :meth:`Reservoir.save` as :class:`trainer.types.Transitions`."""
    if not Path(path).is_file():
        raise FileNotFoundError(f"{path}: no transitions were saved (is the run finished?)")
    with np.load(path, allow_pickle=False) as data:
        return Transitions(*(np.array(data[f]) for f in FIELDS))
