"""The loaded bundle and its atomic swap on reload.

The loaded bundle is the core's :class:`~seerl.served.ServedEnsemble` (one forward, strategy and
member checks and aggregation for the server, the clients and the trainer), immutable once
built; a request takes the current one once and uses it to the end, so every answer comes from exactly one bundle and names it. A reload builds and fully
verifies the next one (sha256 of every file, weights against the spec, a warm-up forward) in a
thread while the current one keeps serving, then swaps one reference.
"""

from __future__ import annotations

import asyncio
import logging
from pathlib import Path

import numpy as np

from seerl.bundle import BundleError, load_bundle
from seerl.embedded import embedded_bundle, embedded_bundles
from seerl.served import ServedEnsemble
from seerl.spaces import BoxSpace, DiscreteSpace, Space

log = logging.getLogger("seerl.server")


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


ONNX_MODULES = ("onnx", "onnxscript", "onnxruntime")  # the 'onnx' extra


def resolve_backend(backend: str) -> str:
    """ "torch" or "onnx": ``auto`` is onnx (the faster on CPU, benchmarks/serve_backends.py)
    when the 'onnx' extra is installed, torch otherwise."""
    if backend != "auto":
        return backend
    import importlib.util

    installed = all(importlib.util.find_spec(m) is not None for m in ONNX_MODULES)
    return "onnx" if installed else "torch"


def load(
    path: str | Path,
    members: str = "selected",
    strategy: str | None = None,
    backend: str = "torch",
    threads: int = 1,
) -> ServedEnsemble:
    """Verify and load a bundle, build its ensemble and run one warm-up forward.

    The one refusal path: ``seerl serve`` calls it before starting the server, the lifespan and
    ``POST /admin/reload`` through :meth:`Runtime.load`. Anything that keeps the bundle from
    serving is a :class:`BundleError` (a 422 on reload, "cannot serve" at start), never an
    exception of another type. ``backend`` "onnx": the fused forward is exported to ONNX and run
    by ONNX Runtime with ``threads`` intra-op threads (``seerl.graph.onnx_policy.with_onnx_forward``).
    """
    try:
        bundle = load_bundle(path, members)
    except BundleError:
        raise
    except Exception as exc:  # a manifest of a shape no check foresaw: still a refusal
        raise BundleError(f"{path}: cannot load the bundle: {type(exc).__name__}: {exc}") from exc
    try:
        loaded = ServedEnsemble.from_bundle(
            bundle, strategy=strategy, selected_only=members == "selected"
        )
    except BundleError:
        raise
    except Exception as exc:  # an unsupported action space, a strategy that does not fit
        raise BundleError(str(exc) or type(exc).__name__) from exc
    if backend == "onnx":
        from seerl.graph.onnx_policy import with_onnx_forward

        try:
            loaded = with_onnx_forward(loaded, threads)
        except (RuntimeError, ValueError) as exc:  # no onnx extra; a stack it cannot export
            raise BundleError(f"the onnx backend cannot run this bundle: {exc}") from exc
    try:
        warm = loaded.forward(zero_observation(bundle.observation_space))
        rows = loaded.resolve(None, None).rows
        loaded.forward(zero_observation(bundle.observation_space), rows)  # the default's stack
    except Exception as exc:  # a bundle whose forward fails must not replace a working one
        raise BundleError(f"warm-up forward failed: {type(exc).__name__}: {exc}") from exc
    # Finite weights can still overflow; a NaN logit would vote (argmax) without a sign.
    fields = [n for n, v in warm._asdict().items() if v is not None and not np.isfinite(v).all()]
    if fields:
        raise BundleError(f"warm-up forward produced non-finite {', '.join(fields)}")
    return loaded


class Runtime:
    """Holds the current :class:`ServedEnsemble`; :meth:`reload` swaps it atomically."""

    def __init__(
        self,
        members: str = "selected",
        strategy: str | None = None,
        backend: str = "torch",
        threads: int = 1,
    ) -> None:
        self.members = members
        self.strategy = strategy
        self.backend, self.threads = resolve_backend(backend), threads
        self._current: ServedEnsemble | None = None
        self._reload_lock = asyncio.Lock()
        self.draining = False

    @property
    def current(self) -> ServedEnsemble | None:
        return self._current

    @property
    def ready(self) -> bool:
        return self._current is not None and not self.draining

    def set(self, loaded: ServedEnsemble) -> None:
        self._current = loaded  # one reference assignment: atomic for every reader

    async def load(self, path: str | Path) -> ServedEnsemble:
        """Load ``path`` in a worker thread; the current bundle serves until it is swapped in."""
        async with self._reload_lock:
            loaded = await asyncio.to_thread(
                load, path, self.members, self.strategy, self.backend, self.threads
            )
            if loaded.default_strategy_note is not None:
                log.warning("%s", loaded.default_strategy_note)
            self.set(loaded)
            log.info(
                "serving bundle %s (%d members, %s forward)",
                loaded.id,
                len(loaded.member_indices),
                self.backend,
            )
            return loaded
