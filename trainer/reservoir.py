"""A uniform sample of K transitions over the whole run: reservoir sampling.

Every transition seen so far is in the sample with probability K / n. Once the sample is full it
uses Li's Algorithm L (1994), which draws how many items to skip before the next replacement, so
an env step that replaces nothing costs one comparison (Algorithm R draws a random number per
item: ~15 µs per 8-env step here, 2 % of an A2C CartPole run). Its uniforms come from the
seeded generator in blocks (a scalar draw from numpy costs ~1 µs, more than the rest of a
replacement). A step with kept rows copies its arrays whole and notes which of its rows go to
which slots; every ``PENDING_STEPS`` such steps (and before any read or save) one gather and one
scatter per field move them into the sample. The sample, the counters, the generator state and
the unused uniforms of the current block are saved together (``.npz``, no pickle), so a resumed
run keeps sampling exactly as the uninterrupted one.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from trainer.types import Transitions

FIELDS = ("obs", "actions", "rewards", "next_obs", "dones")
UNIFORM_BLOCK = 1024  # uniforms drawn from the generator at a time
PENDING_STEPS = 64  # env steps with kept rows whose copy is deferred, at most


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
        self._uniforms: list[float] = []  # the current block, drawn from rng, used from the end
        # Deferred copies: the steps' arrays, and for each kept row its row in their concatenation
        # and its slot in the sample, in stream order.
        self._pending: list[tuple] = []
        self._pending_rows: list[int] = []
        self._pending_slots: list[int] = []
        self._pending_size = 0  # rows in the pending steps

    def _uniform(self) -> float:
        """The next U[0, 1) of the stream (blocks of UNIFORM_BLOCK from the generator)."""
        if not self._uniforms:
            self._uniforms = self.rng.random(UNIFORM_BLOCK)[::-1].tolist()
        return self._uniforms.pop()

    def _draw_w(self) -> float:
        return math.exp(math.log(1.0 - self._uniform()) / self.capacity)  # U in (0, 1]

    def _skip(self) -> int:
        # Items passed over before the next replacement: floor(log U / log(1 - W)).
        return math.floor(math.log(1.0 - self._uniform()) / math.log1p(-self.w))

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
        capacity = self.capacity
        positions: list[int] = []  # rows of this step that enter the sample, in stream order
        slots: list[int] = []
        if start < capacity:  # still filling: keep everything up to K
            fill_stop = min(stop, capacity)
            positions = list(range(fill_stop - start))
            slots = list(range(start, fill_stop))
            if fill_stop == capacity:  # just filled: start Algorithm L
                self.w = self._draw_w()
                self.next_accept = capacity + self._skip()
        while capacity <= self.next_accept < stop:
            positions.append(self.next_accept - start)
            slots.append(min(int(self._uniform() * capacity), capacity - 1))
            self.w *= self._draw_w()
            self.next_accept += self._skip() + 1
        if not positions:
            return
        base = self._pending_size
        # Copies, not references: SB3 changes arrays it got from the env in place (on-policy
        # learners add the bootstrapped value to the reward of a truncated episode's last step).
        self._pending.append(
            (
                np.array(obs),
                np.array(actions),
                np.array(rewards, dtype=np.float32),
                np.array(next_obs),
                np.array(dones, dtype=np.float32),
            )
        )
        self._pending_rows.extend(base + p for p in positions)
        self._pending_slots.extend(slots)
        self._pending_size += n
        if len(self._pending) >= PENDING_STEPS:
            self._flush()

    def _flush(self) -> None:
        """Copy the deferred rows into the sample (the last row offered for a slot wins)."""
        if not self._pending:
            return
        columns = [
            np.concatenate([np.asarray(step[f]) for step in self._pending]) for f in range(5)
        ]
        columns[2] = columns[2].astype(np.float32)  # rewards
        columns[4] = columns[4].astype(np.float32)  # dones
        if self.arrays is None:
            self._allocate(dict(zip(FIELDS, columns, strict=True)))
        rows, where = np.asarray(self._pending_rows), np.asarray(self._pending_slots)
        # A slot offered twice keeps the later row, as in the sequential algorithm.
        _, last_from_end = np.unique(where[::-1], return_index=True)
        keep = len(where) - 1 - last_from_end
        for key, values in zip(FIELDS, columns, strict=True):
            self.arrays[key][where[keep]] = values[rows[keep]]  # type: ignore[index]
        self._pending.clear()
        self._pending_rows.clear()
        self._pending_slots.clear()
        self._pending_size = 0

    def transitions(self) -> Transitions:
        """The current sample (fewer than K rows until K transitions were seen)."""
        self._flush()
        if self.arrays is None:
            raise ValueError("the reservoir is empty: no transition was recorded")
        k = len(self)
        return Transitions(*(self.arrays[f][:k] for f in FIELDS))

    def save(self, path: Path) -> None:
        """Write sample, counter and generator state to ``path`` (.npz) atomically."""
        path = Path(path)
        self._flush()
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
                uniforms=np.array(self._uniforms, dtype=np.float64),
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
            if "uniforms" in data:  # the unused rest of the block the saved run was drawing from
                res._uniforms = data["uniforms"].tolist()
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
