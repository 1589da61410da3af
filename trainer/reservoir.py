"""A uniform sample of K transitions over the whole run: reservoir sampling (Vitter's Algorithm R).

Every transition seen so far is in the sample with probability K / n. The sample, the counter and
the generator state are saved together (``.npz``, no pickle), so a resumed run keeps sampling
uniformly over all of its steps.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from trainer.types import Transitions

FIELDS = ("obs", "actions", "rewards", "next_obs", "dones")


class Reservoir:
    """Algorithm R over (s, a, r, s', done), vectorised over the envs of one step."""

    def __init__(self, capacity: int, seed: int) -> None:
        if capacity < 1:
            raise ValueError(f"the reservoir needs capacity >= 1, got {capacity}")
        self.capacity = int(capacity)  # K
        self.seen = 0  # n, transitions offered so far
        self.rng = np.random.default_rng(seed)
        self.arrays: dict[str, np.ndarray] | None = None  # allocated at the first transition

    def __len__(self) -> int:
        return min(self.seen, self.capacity)

    def _allocate(self, batch: dict[str, np.ndarray]) -> None:
        self.arrays = {
            k: np.zeros((self.capacity, *v.shape[1:]), dtype=v.dtype) for k, v in batch.items()
        }

    def add(self, obs, actions, rewards, next_obs, dones) -> None:
        """Offer one env step of every env: arrays with a leading (n_envs,) axis."""
        n = len(rewards)
        if self.seen + n <= self.capacity:  # still filling: keep everything, in order
            slots = np.arange(self.seen, self.seen + n)
        else:
            # Algorithm R: the k-th item (1-based) replaces a uniform slot in [0, k) when that
            # slot is < K (k <= K: slot k-1, i.e. kept).
            counts = self.seen + 1 + np.arange(n)
            slots = np.where(counts <= self.capacity, counts - 1, self.rng.integers(0, counts))
        keep = slots < self.capacity
        self.seen += n
        if not keep.any():  # the common case once full: nothing to copy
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
        for key, values in batch.items():
            # Later items overwrite earlier ones in the same slot, as in the sequential algorithm.
            self.arrays[key][slots[keep]] = values[keep]  # type: ignore[index]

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
