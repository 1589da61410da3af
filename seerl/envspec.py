"""Environment specs: enough JSON for a client to rebuild the env a bundle was trained on.

``manifest["env"]`` is ``{"id": ..., "kwargs": {...}, "wrappers": [{"name": ..., "kwargs": {...}}]}``
with wrappers applied in order. The trainer writes it, the clients rebuild from it, so the served
policy sees exactly the observations it was trained on (Atari preprocessing, frame stack).

This module imports gymnasium only inside its functions, so the core stays importable (and the
server runs) without it. Every Atari id that ale-py registers (``Pong-v4``, ``PongNoFrameskip-v4``,
``ALE/Pong-v5``) is known once :func:`register_envs` ran; an unknown id is refused with the nearest
registered one (:func:`env_spec_of`).
"""

from __future__ import annotations

import copy
import difflib
import importlib.util
import re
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
    """The standard Atari env spec: the env without its own frame skip, then preprocessing + stack.

    ``AtariPreprocessing`` skips (and max-pools) 4 frames itself, so the env's own frame skip is
    off whatever the id registers (``Pong-v4`` draws 2..4). Sticky actions follow the id: 0.25 for
    ``ALE/*-v5`` (Machado et al. 2018), the registered value otherwise (0 for ``*-v4``).
    """
    kwargs: dict[str, Any] = {"frameskip": 1}
    if env_id.startswith("ALE/"):
        kwargs["repeat_action_probability"] = 0.25
    kwargs.update(env_kwargs)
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
    module, _, name = path.rpartition(".")
    return getattr(importlib.import_module(module), name)


ATARI_EXTRA = "Atari envs need the 'atari' extra: pip install 'seerl[atari]' (ale-py)"
_VERSION = re.compile(r"^(?P<name>.+)-v(?P<version>\d+)$")


def register_envs() -> None:
    """Register ale-py's Atari ids with gymnasium when ale-py is installed (importing it is what
    registers them: ~25 ms, once per process); without it nothing happens."""
    try:
        import ale_py
    except ImportError:
        return
    import gymnasium as gym

    gym.register_envs(ale_py)


def could_be_atari(env_id: str) -> bool:
    """Whether ``env_id`` names an ALE game (ale-py not installed: only the ``ALE/`` namespace
    and the classic ``*NoFrameskip-v4`` form can be told apart)."""
    return env_id.startswith("ALE/") or "NoFrameskip" in env_id


def suggest_env_id(env_id: str, known: list[str]) -> str | None:
    """The registered id nearest to ``env_id``: the same name under ``ALE/``, else the same name
    and version spelled otherwise, else its newest version, else the closest spelling (difflib)."""
    if f"ALE/{env_id}" in known:
        return f"ALE/{env_id}"
    match = _VERSION.match(env_id)
    if match is not None:
        name = match["name"].lower()
        versions = []
        for candidate in known:
            other = _VERSION.match(candidate)
            if other is not None and other["name"].lower().removeprefix("ale/") == name:
                versions.append((int(other["version"]), candidate))
        same = [c for v, c in versions if v == int(match["version"])]
        if same:  # a spelling slip in the name (``pong-v4``): the same version
            return same[0]
        if versions:
            return max(versions)[1]
    close = difflib.get_close_matches(env_id, known, n=1, cutoff=0.6)
    if not close:
        by_lower = {k.lower(): k for k in known}
        close = [by_lower[c] for c in difflib.get_close_matches(env_id.lower(), list(by_lower))]
    return close[0] if close else None


def env_spec_of(env_id: str):
    """gymnasium's ``EnvSpec`` of ``env_id`` (Atari ids included); a ``ValueError`` naming the
    nearest registered id when gymnasium does not know it."""
    import gymnasium as gym

    register_envs()
    module, _, name = env_id.rpartition(":")
    if module:  # "package.module:Env-v0", as gym.make: the module registers the env
        try:
            importlib.import_module(module)
        except ImportError as exc:
            raise ValueError(f"env {env_id!r}: cannot import {module!r} ({exc})") from exc
    try:
        return gym.spec(name)
    except gym.error.Error:
        pass
    known = sorted(gym.registry)
    message = f"unknown env {env_id!r}"
    suggestion = suggest_env_id(name, known)
    if suggestion is not None:
        message += f"; did you mean {suggestion!r}?"
    else:
        message += "; see gymnasium's registry (gymnasium.pprint_registry())"
    if could_be_atari(env_id) and importlib.util.find_spec("ale_py") is None:
        message += f" ({ATARI_EXTRA})"
    raise ValueError(message)


def quiet_mujoco() -> None:
    """Route MuJoCo's warnings through Python's logging instead of stderr and a MUJOCO_LOG.TXT in
    the working directory (MuJoCo's default handler writes both).

    Deprecation notices about gymnasium's own model files (``settotalmass``) are dropped: the
    user cannot act on them. Other warnings go to the ``seerl.mujoco`` logger, once each.
    """
    try:
        import mujoco
    except ImportError:
        return
    if getattr(mujoco.get_mju_user_warning(), "__module__", None) == __name__:
        return  # installed already
    mujoco.set_mju_user_warning(_mujoco_warning)


_MUJOCO_SEEN: set[str] = set()


def _mujoco_warning(message: str) -> None:
    import logging

    if "deprecated" in message or message in _MUJOCO_SEEN:
        return
    _MUJOCO_SEEN.add(message)
    logging.getLogger("seerl.mujoco").warning("MuJoCo: %s", message)


def make_env(spec: dict, *, render_mode: str | None = None):
    """Build the gymnasium env of ``spec`` (ale-py's ids included); a ``ValueError`` when the id is
    unknown (naming the nearest one) or the env cannot be made."""
    import gymnasium as gym

    spec = validate_env_spec(spec)
    registered = env_spec_of(spec["id"])
    if "mujoco" in str(registered.entry_point):
        quiet_mujoco()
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
