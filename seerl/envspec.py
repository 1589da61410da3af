"""Environment specs: enough JSON for a client to rebuild the env a bundle was trained on.

``manifest["env"]`` is ``{"id": ..., "kwargs": {...}, "wrappers": [{"name": ..., "kwargs": {...}}]}``
with wrappers applied in order. The trainer writes it, the clients rebuild from it, so the served
policy sees exactly the observations it was trained on (Atari preprocessing, frame stack).

This module imports gymnasium only inside :func:`make_env`, so the core stays importable (and the
server runs) without it.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

# wrapper name -> (gymnasium attribute path, one-line description)
WRAPPERS: dict[str, tuple[str, str]] = {
    "atari_preprocessing": (
        "gymnasium.wrappers.AtariPreprocessing",
        "noop starts, frame skip with max-pool, grayscale, resize to 84x84 (Machado et al. 2018)",
    ),
    "frame_stack": ("gymnasium.wrappers.FrameStackObservation", "stack the last k observations"),
    "flatten_observation": ("gymnasium.wrappers.FlattenObservation", "flatten to a vector"),
    "time_limit": ("gymnasium.wrappers.TimeLimit", "truncate episodes at max_episode_steps"),
}


def atari_spec(env_id: str, *, frame_stack: int = 4, **env_kwargs: Any) -> dict:
    """The standard Atari env spec: v5 env without its own frame skip, then preprocessing + stack."""
    kwargs = {"frameskip": 1, "repeat_action_probability": 0.25, **env_kwargs}
    return {
        "id": env_id,
        "kwargs": kwargs,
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
            {"name": "frame_stack", "kwargs": {"stack_size": frame_stack}},
        ],
    }


def plain_spec(env_id: str, **env_kwargs: Any) -> dict:
    return {"id": env_id, "kwargs": dict(env_kwargs), "wrappers": []}


def validate_env_spec(spec: Any) -> dict:
    """Check the structure of an env spec; return a normalised deep copy."""
    if not isinstance(spec, dict) or not isinstance(spec.get("id"), str) or not spec["id"]:
        raise ValueError(f"an env spec is an object with a non-empty 'id', got {spec!r}")
    out = {"id": spec["id"], "kwargs": dict(spec.get("kwargs") or {}), "wrappers": []}
    for w in spec.get("wrappers") or []:
        if not isinstance(w, dict) or w.get("name") not in WRAPPERS:
            raise ValueError(f"unknown env wrapper {w!r}; known: {sorted(WRAPPERS)}")
        out["wrappers"].append({"name": w["name"], "kwargs": dict(w.get("kwargs") or {})})
    return copy.deepcopy(out)


def _resolve(path: str) -> Callable:
    import importlib

    module, _, name = path.rpartition(".")
    return getattr(importlib.import_module(module), name)


def make_env(spec: dict, *, render_mode: str | None = None):
    """Build the gymnasium env of ``spec`` (registers ale-py for ``ALE/`` ids)."""
    import gymnasium as gym

    spec = validate_env_spec(spec)
    if spec["id"].startswith("ALE/"):
        try:
            import ale_py
        except ImportError as exc:  # pragma: no cover - depends on the install
            raise ValueError(
                "Atari envs need the 'atari' extra: pip install 'seerl[atari]'"
            ) from exc
        gym.register_envs(ale_py)
    kwargs = dict(spec["kwargs"])
    if render_mode is not None:
        kwargs["render_mode"] = render_mode
    try:
        env = gym.make(spec["id"], **kwargs)
    except gym.error.Error as exc:
        raise ValueError(f"cannot make env {spec['id']!r}: {exc}") from exc
    for w in spec["wrappers"]:
        env = _resolve(WRAPPERS[w["name"]][0])(env, **w["kwargs"])
    return env
