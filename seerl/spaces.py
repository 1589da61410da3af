"""Observation and action spaces as plain JSON, and checks of arrays against them.

The bundle stores spaces as JSON so that the server and the clients never need gymnasium to know
what an observation must look like. ``space_to_json`` duck-types gymnasium's ``Box``/``Discrete``
(no import), so the core stays free of gymnasium.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

# Elements of one observation or action: a 4 x 84 x 84 Atari stack has 28,224; the cap keeps a
# space read from JSON from allocating its bounds at any size a file claims.
MAX_BOX_SIZE = 1 << 22


@dataclass(frozen=True)
class BoxSpace:
    """A box of ``shape`` with per-element bounds (may be infinite)."""

    shape: tuple[int, ...]
    dtype: str
    low: np.ndarray
    high: np.ndarray
    type: str = "box"

    @property
    def size(self) -> int:
        return int(np.prod(self.shape)) if self.shape else 1

    @property
    def bounded(self) -> bool:
        return bool(np.all(np.isfinite(self.low)) and np.all(np.isfinite(self.high)))


@dataclass(frozen=True)
class DiscreteSpace:
    """``n`` actions (or observations) ``0 .. n-1``."""

    n: int
    type: str = "discrete"
    shape: tuple[int, ...] = ()
    dtype: str = "int64"


Space = BoxSpace | DiscreteSpace


def _bound_to_json(values: np.ndarray) -> list:
    # JSON has no infinity: keep them as strings a reader maps back.
    def one(x: float) -> float | str:
        if np.isposinf(x):
            return "inf"
        if np.isneginf(x):
            return "-inf"
        return float(x)

    return [one(float(x)) for x in np.asarray(values, dtype=np.float64).ravel()]


def _bound_from_json(values: Any, shape: tuple[int, ...]) -> np.ndarray:
    flat = np.array([float(v) for v in np.asarray(values, dtype=object).ravel()], dtype=np.float64)
    if flat.size == 1 and int(np.prod(shape)) != 1:
        flat = np.full(int(np.prod(shape)), flat[0])
    return flat.reshape(shape)


def space_to_json(space: Any) -> dict:
    """JSON form of a gymnasium ``Box``/``Discrete`` or of a :class:`BoxSpace`/:class:`DiscreteSpace`."""
    if hasattr(space, "n") and not hasattr(space, "low"):
        start = int(getattr(space, "start", 0))
        if start != 0:
            raise ValueError(f"discrete spaces must start at 0, got start={start}")
        return {"type": "discrete", "n": int(space.n)}
    if hasattr(space, "low") and hasattr(space, "high"):
        shape = tuple(int(s) for s in space.shape)
        return {
            "type": "box",
            "shape": list(shape),
            "dtype": str(np.dtype(space.dtype)),
            "low": _bound_to_json(np.broadcast_to(space.low, shape)),
            "high": _bound_to_json(np.broadcast_to(space.high, shape)),
        }
    raise ValueError(
        f"unsupported space {space!r}: SEERL handles Box and Discrete spaces "
        "(flatten Dict/Tuple spaces with a wrapper first)"
    )


def space_from_json(spec: dict) -> Space:
    """Inverse of :func:`space_to_json`, with a clear error on a malformed spec."""
    if not isinstance(spec, dict) or "type" not in spec:
        raise ValueError(f"a space must be a JSON object with a 'type', got {spec!r}")
    kind = spec["type"]
    if kind == "discrete":
        n = int(spec["n"])
        if n < 1:
            raise ValueError(f"a discrete space needs n >= 1, got {n}")
        return DiscreteSpace(n=n)
    if kind == "box":
        shape = tuple(int(s) for s in spec["shape"])
        if any(s < 1 for s in shape):
            raise ValueError(f"a box space needs dimensions >= 1, got shape {list(shape)}")
        size = math.prod(shape)
        if size > MAX_BOX_SIZE:  # checked before its bounds are broadcast to the shape
            raise ValueError(f"a box space of {size} elements; at most {MAX_BOX_SIZE}")
        dtype = str(np.dtype(spec.get("dtype", "float32")))
        return BoxSpace(
            shape=shape,
            dtype=dtype,
            low=_bound_from_json(spec["low"], shape),
            high=_bound_from_json(spec["high"], shape),
        )
    raise ValueError(f"unknown space type {kind!r}; expected 'box' or 'discrete'")


def check_observations(obs: np.ndarray, space: Space, *, batched: bool) -> np.ndarray:
    """Validate ``obs`` against ``space`` and return it as a (N, *shape) array.

    Raises ``ValueError`` naming the expected shape/dtype when the array does not fit, contains
    NaN/Inf, or (for integer images) lies outside the declared bounds.
    """
    arr = np.asarray(obs)
    expected = (
        space.shape if isinstance(space, BoxSpace) else ()
    )  # a discrete observation is one integer
    if not batched:
        arr = arr[None, ...]
    if arr.ndim != len(expected) + 1 or tuple(arr.shape[1:]) != tuple(expected):
        want = f"(N, {', '.join(map(str, expected))})" if batched else f"{tuple(expected)}"
        got = tuple(arr.shape[1:]) if not batched else tuple(arr.shape)
        hint = ""
        if not batched and arr.ndim == len(expected) + 2 and tuple(arr.shape[2:]) == expected:
            n = arr.shape[1]
            hint = (
                f"; this is a batch of {n} observation{'' if n == 1 else 's'}: send it as "
                "'observations' (act_batch in the Python clients)"
            )
        raise ValueError(
            f"observation shape {got} does not match the observation space: expected {want}{hint}"
        )
    if arr.shape[0] == 0:
        raise ValueError("empty batch: 'observations' needs at least one observation")
    kind = arr.dtype.kind  # b bool, i/u integers, f floats, c complex; anything else refused
    if kind not in "biufc":
        raise ValueError(f"observations must be numbers, got dtype {arr.dtype}")
    if isinstance(space, DiscreteSpace):
        if kind not in "iu" and not np.all(np.mod(arr, 1) == 0):
            raise ValueError(f"a discrete observation is an integer in [0, {space.n})")
        arr = arr.astype(np.int64)
        if np.any(arr < 0) or np.any(arr >= space.n):
            raise ValueError(f"a discrete observation is an integer in [0, {space.n})")
        return arr
    target = np.dtype(space.dtype)
    if target.kind in "iu":
        # Images (Atari uint8): values must be integers inside the box.
        if kind not in "iu" and (not np.isfinite(arr).all() or not (np.mod(arr, 1) == 0).all()):
            raise ValueError(f"observations must be integers of dtype {target} (images)")
        if np.any(arr < space.low) or np.any(arr > space.high):
            lo, hi = float(np.min(space.low)), float(np.max(space.high))
            raise ValueError(f"observation values must lie in [{lo:g}, {hi:g}] ({target})")
        return arr.astype(target, copy=False)
    # A value too large for float32 becomes inf here and is refused just below.
    with np.errstate(over="ignore", invalid="ignore"):
        arr = arr.astype(np.float32, copy=False)
    if not np.isfinite(arr).all():
        raise ValueError("observations must be finite: found NaN or Inf")
    return arr


def sample_observations(space: Space, n: int, rng: np.random.Generator) -> np.ndarray:
    """n random observations inside ``space``, as ``check_observations`` returns them.

    Uniform within finite bounds (integers for integer boxes and discrete spaces), standard normal
    along a dimension without finite bounds.
    """
    if isinstance(space, DiscreteSpace):
        return rng.integers(0, space.n, size=n).astype(np.int64)
    shape = (n, *space.shape)
    target = np.dtype(space.dtype)
    if target.kind in "iu":
        low, high = np.broadcast_to(space.low, shape), np.broadcast_to(space.high, shape)
        return rng.integers(low.astype(np.int64), high.astype(np.int64), endpoint=True).astype(
            target
        )
    finite = np.isfinite(space.low) & np.isfinite(space.high)
    low = np.where(finite, space.low, 0.0)
    high = np.where(finite, space.high, 0.0)
    uniform = low + rng.random(shape) * (high - low)
    return np.where(finite, uniform, rng.standard_normal(shape)).astype(np.float32)
