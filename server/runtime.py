"""The loaded bundle and its atomic swap on reload.

A :class:`LoadedBundle` is immutable once built; a request takes the current one once and uses it
to the end, so every answer comes from exactly one bundle and names it. A reload builds and fully
verifies the next one (sha256 of every file, weights against the spec, a warm-up forward) in a
thread while the current one keeps serving, then swaps one reference.
"""

from __future__ import annotations

import asyncio
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from seerl.bundle import Bundle, BundleError, load_bundle
from seerl.combine import MemberOutputs, member_outputs
from seerl.embedded import embedded_bundle, embedded_bundles
from seerl.ensemble import StackedEnsemble, action_kind
from seerl.spaces import BoxSpace, DiscreteSpace, Space
from seerl.strategies import strategies_for
from seerl.strategies.checks import check_bounds

log = logging.getLogger("seerl.server")


@dataclass(frozen=True, eq=False)
class LoadedBundle:
    """A verified bundle with its stacked ensemble and everything a request needs precomputed."""

    bundle: Bundle
    ensemble: StackedEnsemble
    kind: str  # "discrete" | "continuous"
    member_indices: tuple[int, ...]  # snapshot indices, in stack order
    position: dict[int, int]  # snapshot index -> row of the stack
    weights: np.ndarray  # (m,) selection weights from the manifest
    low: np.ndarray | None  # action bounds (action_shape), continuous only
    high: np.ndarray | None
    strategies: tuple[str, ...]  # strategies valid for the action space
    default_strategy: str
    flat_bounds: tuple[np.ndarray, np.ndarray] | None = None  # check_bounds(low, high), once

    @property
    def id(self) -> str:
        return self.bundle.id

    @property
    def observation_space(self) -> Space:
        return self.bundle.observation_space

    @property
    def action_space(self) -> Space:
        return self.bundle.action_space

    def forward(self, obs: np.ndarray) -> MemberOutputs:
        """obs (N, *obs_shape), validated -> the members' outputs. Thread-safe (no grad, no state)."""
        return member_outputs(self.ensemble, obs)


def zero_observation(space: Space, n: int = 1) -> np.ndarray:
    """A valid batch of n observations (for the warm-up forward)."""
    if isinstance(space, DiscreteSpace):
        return np.zeros(n, dtype=np.int64)
    assert isinstance(space, BoxSpace)
    low = np.where(np.isfinite(space.low), space.low, 0.0)
    high = np.where(np.isfinite(space.high), space.high, 0.0)
    value = np.clip(0.0, low, high)
    dtype = (
        np.dtype(space.dtype) if np.issubdtype(np.dtype(space.dtype), np.integer) else np.float32
    )
    return np.broadcast_to(value, (n, *space.shape)).astype(dtype)


def resolve_bundle_path(path: str | Path | None) -> Path:
    """The bundle directory to serve: the given one, the embedded bundle of that name when no such
    path exists (``seerl serve hopper-sac``), or the embedded default (clear error if none)."""
    if path is None or str(path) == "":
        return embedded_bundle()
    given = Path(path)
    if not given.exists() and given.name == str(path) and str(path) in embedded_bundles():
        return embedded_bundle(str(path))
    return given


def load(path: str | Path, members: str = "selected", strategy: str | None = None) -> LoadedBundle:
    """Verify and load a bundle, build its ensemble and run one warm-up forward.

    Raises :class:`BundleError` (a 4xx on reload) when the bundle cannot be trusted or served.
    """
    try:
        bundle = load_bundle(path, members)
    except BundleError:
        raise
    except (KeyError, TypeError, ValueError, OSError) as exc:  # a manifest of the wrong shape
        raise BundleError(f"{path}: cannot load the bundle: {type(exc).__name__}: {exc}") from exc
    try:
        kind = action_kind(bundle.action_space)
    except ValueError as exc:
        raise BundleError(str(exc)) from exc
    valid = tuple(strategies_for(kind))
    if strategy is not None and strategy not in valid:
        raise BundleError(
            f"strategy {strategy!r} does not fit this bundle's {kind} action space; "
            f"valid: {list(valid)}"
        )
    default = strategy or bundle.manifest.get("default_strategy")
    if default not in valid:
        if default is not None:
            log.warning("bundle default_strategy %r does not fit; using %r", default, valid[0])
        default = valid[0]
    low = high = None
    if isinstance(bundle.action_space, BoxSpace):
        low, high = bundle.action_space.low, bundle.action_space.high
    loaded = LoadedBundle(
        bundle=bundle,
        ensemble=bundle.ensemble(),
        kind=kind,
        member_indices=tuple(bundle.member_indices),
        position={idx: k for k, idx in enumerate(bundle.member_indices)},
        weights=np.asarray(bundle.weights, dtype=np.float64),
        low=low,
        high=high,
        strategies=valid,
        default_strategy=str(default),
        flat_bounds=None if low is None else check_bounds(low, high, tuple(low.shape)),
    )
    try:
        warm = loaded.forward(zero_observation(bundle.observation_space))
    except Exception as exc:  # a bundle whose forward fails must not replace a working one
        raise BundleError(f"warm-up forward failed: {type(exc).__name__}: {exc}") from exc
    if not np.all(np.isfinite(warm.action)):
        raise BundleError("warm-up forward produced non-finite actions")
    return loaded


class Runtime:
    """Holds the current :class:`LoadedBundle`; :meth:`reload` swaps it atomically."""

    def __init__(self, members: str = "selected", strategy: str | None = None) -> None:
        self.members = members
        self.strategy = strategy
        self._current: LoadedBundle | None = None
        self._reload_lock = asyncio.Lock()
        self.draining = False

    @property
    def current(self) -> LoadedBundle | None:
        return self._current

    @property
    def ready(self) -> bool:
        return self._current is not None and not self.draining

    def set(self, loaded: LoadedBundle) -> None:
        self._current = loaded  # one reference assignment: atomic for every reader

    async def load(self, path: str | Path) -> LoadedBundle:
        """Load ``path`` in a worker thread; the current bundle serves until it is swapped in."""
        async with self._reload_lock:
            loaded = await asyncio.to_thread(load, path, self.members, self.strategy)
            self.set(loaded)
            log.info("serving bundle %s (%d members)", loaded.id, len(loaded.member_indices))
            return loaded
