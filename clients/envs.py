"""Rebuild the env a bundle was trained on, from ``GET /info`` or the bundle manifest.

The env spec (id, kwargs, wrappers such as Atari preprocessing and frame stacking) comes from the
bundle, so the served policy sees exactly the observations it was trained on; the env is rebuilt
by the core's :func:`seerl.envspec.make_env` and then checked against the bundle's spaces.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from seerl.envspec import make_env, validate_env_spec
from seerl.spaces import space_to_json


def env_spec_for(info: dict, env_id: str | None = None) -> dict:
    """The env spec of a bundle (``/info`` or manifest); ``env_id`` swaps the id, keeping the
    kwargs and wrappers (a mismatch of spaces is caught by :func:`check_spaces`)."""
    spec = validate_env_spec(info.get("env"))
    if env_id is not None and env_id != spec["id"]:
        spec = {**spec, "id": env_id}
    return spec


def build_env(spec: dict, *, render_mode: str | None = None):
    """One env of ``spec``; every failure to make it is a ``ValueError`` naming the env."""
    try:
        return make_env(spec, render_mode=render_mode)
    except ValueError:
        raise
    except Exception as exc:  # e.g. TypeError on kwargs that another env id does not take
        raise ValueError(f"cannot make env {spec.get('id')!r}: {exc}") from exc


def _describe(space: dict) -> str:
    if space.get("type") == "discrete":
        return f"Discrete({space['n']})"
    low, high = np.asarray(space["low"], dtype=object), np.asarray(space["high"], dtype=object)
    bounds = ""
    if low.size and len({str(v) for v in low.ravel()}) == 1:
        bounds = f", [{low.ravel()[0]}, {high.ravel()[0]}]"
    return f"Box({tuple(space['shape'])}, {space.get('dtype')}{bounds})"


def _bounds_equal(a: dict, b: dict) -> bool:
    def arr(values: list) -> np.ndarray:
        return np.array([float(v) for v in values], dtype=np.float64)

    return bool(
        np.allclose(arr(a["low"]), arr(b["low"]), rtol=1e-6, atol=1e-6)
        and np.allclose(arr(a["high"]), arr(b["high"]), rtol=1e-6, atol=1e-6)
    )


def spaces_match(env_space: dict, bundle_space: dict, *, action: bool) -> bool:
    """Same type and shape (and dtype for observations; bounds for box actions, whose units
    the policy's actions are in)."""
    if env_space["type"] != bundle_space["type"]:
        return False
    if env_space["type"] == "discrete":
        return int(env_space["n"]) == int(bundle_space["n"])
    if list(env_space["shape"]) != list(bundle_space["shape"]):
        return False
    if action:
        return _bounds_equal(env_space, bundle_space)
    return np.dtype(env_space["dtype"]) == np.dtype(bundle_space.get("dtype", "float32"))


def check_spaces(observation_space: Any, action_space: Any, info: dict, env_id: str) -> None:
    """Raise ``ValueError`` naming both sides when the env's spaces are not the bundle's."""
    bundle = info.get("bundle", "the bundle")
    for what, env_space, key in (
        ("observation", observation_space, "observation_space"),
        ("action", action_space, "action_space"),
    ):
        mine, theirs = space_to_json(env_space), info[key]
        if not spaces_match(mine, theirs, action=what == "action"):
            raise ValueError(
                f"env {env_id!r} does not fit bundle {bundle} (trained on "
                f"{info['env']['id']!r}): its {what} space is {_describe(mine)}, "
                f"the bundle's is {_describe(theirs)}"
            )


def make_vec_env(spec: dict, n_envs: int = 1, *, asynchronous: bool | None = None):
    """A gymnasium vector env of ``n_envs`` copies with autoreset off (the caller resets each
    finished copy with the next episode's seed). Subprocesses (``AsyncVectorEnv``) when
    ``n_envs > 1`` unless ``asynchronous`` says otherwise."""
    import gymnasium as gym
    from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

    if n_envs < 1:
        raise ValueError(f"n_envs must be >= 1, got {n_envs}")
    build_env(spec).close()  # fail here, in this process, with a clear message
    fns = [functools.partial(build_env, spec) for _ in range(n_envs)]
    use_async = n_envs > 1 if asynchronous is None else asynchronous
    cls = AsyncVectorEnv if use_async else SyncVectorEnv
    env: gym.vector.VectorEnv = cls(fns, autoreset_mode=AutoresetMode.DISABLED)
    return env


def make_checked_vec_env(info: dict, env_id: str | None = None, n_envs: int = 1, **kwargs: Any):
    """:func:`make_vec_env` for the bundle described by ``info``, checked against its spaces."""
    spec = env_spec_for(info, env_id)
    env = make_vec_env(spec, n_envs, **kwargs)
    try:
        check_spaces(env.single_observation_space, env.single_action_space, info, spec["id"])
    except ValueError:
        env.close()
        raise
    return env


def make_checked_env(info: dict, env_id: str | None = None, *, render_mode: str | None = None):
    """One (not vectorised) env for the bundle described by ``info``, checked against its spaces."""
    spec = env_spec_for(info, env_id)
    env = build_env(spec, render_mode=render_mode)
    try:
        check_spaces(env.observation_space, env.action_space, info, spec["id"])
    except ValueError:
        env.close()
        raise
    return env


def to_gym_space(space: dict):
    """A gymnasium space from its JSON form (``seerl.spaces``)."""
    from gymnasium import spaces

    if space["type"] == "discrete":
        return spaces.Discrete(int(space["n"]))
    shape = tuple(int(s) for s in space["shape"])

    def bound(values: list) -> np.ndarray:
        return np.array([float(v) for v in values], dtype=np.float64).reshape(shape)

    dtype = np.dtype(space.get("dtype", "float32"))
    low, high = bound(space["low"]), bound(space["high"])
    if np.issubdtype(dtype, np.floating):  # same precision as the space: no gymnasium warning
        low, high = low.astype(dtype), high.astype(dtype)
    return spaces.Box(low, high, shape=shape, dtype=dtype)
