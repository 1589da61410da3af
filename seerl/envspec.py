"""Environment specs: enough JSON for a client to rebuild the env a bundle was trained on.

``manifest["env"]`` is ``{"id": ..., "kwargs": {...}, "wrappers": [{"name": ..., "kwargs": {...}}]}``
with wrappers applied in order. The trainer writes it, the clients rebuild from it, so the served
policy sees exactly the observations it was trained on (Atari preprocessing, frame stack).

A spec records the evaluation env (:func:`make_env`): for Atari, whole games with unclipped
returns. The training chain is derived from it, per wrapper record (:data:`WRAPPERS`,
``make_env(spec, training=True)``): for Atari, SB3's ``AtariWrapper`` as RL Zoo trains, a life
loss ending the episode. Both chains give the same observations up to the first lost life.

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
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class EnvWrapper:
    """One wrapper an env spec may name: what it is, and how the training chain differs."""

    path: str  # attribute path of the wrapper class, imported when a spec uses it
    description: str
    # kwargs the training chain sets instead; None: the wrapper is left out of training
    training: dict[str, Any] | None = field(default_factory=dict)
    # training's Monitor (SB3's make_vec_env) goes inside this wrapper: its episodes whole games
    monitor_inside: bool = False
    tuple_kwargs: tuple[str, ...] = ()  # kwargs JSON holds as lists, the wrapper takes as tuples
    modules: tuple[str, ...] = ()  # imports it needs beyond gymnasium (checked before building)


SB3_ATARI = "stable_baselines3.common.atari_wrappers.AtariWrapper"
WRAPPERS: dict[str, EnvWrapper] = {
    "atari": EnvWrapper(
        SB3_ATARI,
        "SB3's AtariWrapper: noop starts, frame skip with max-pool, FIRE on reset where the game "
        "has it, 84x84 grayscale; in training a life loss also ends the episode (RL Zoo's preset)",
        training={"terminal_on_life_loss": True},
        monitor_inside=True,
        modules=("cv2",),
    ),
    "after_life_loss": EnvWrapper(
        "seerl.atari_wrappers.AfterLifeLoss",
        "after a lost life, the steps training takes between two lives (no-op; FIRE, 2 in games "
        "with FIRE)",
        training=None,  # training ends the episode at the life loss instead
    ),
    "reshape_observation": EnvWrapper(
        "gymnasium.wrappers.ReshapeObservation",
        "reshape observations ((84, 84, 1) frames to (84, 84))",
        tuple_kwargs=("shape",),
    ),
    "frame_stack": EnvWrapper(
        "gymnasium.wrappers.FrameStackObservation", "stack the last k observations"
    ),
    # The Atari spec SEERL recorded before it used SB3's wrappers: kept so those bundles play.
    "atari_preprocessing": EnvWrapper(
        "gymnasium.wrappers.AtariPreprocessing",
        "gymnasium's noop starts, frame skip with max-pool, grayscale, 84x84 (Machado et al. 2018)",
    ),
    "flatten_observation": EnvWrapper(
        "gymnasium.wrappers.FlattenObservation", "flatten to a vector"
    ),
    "time_limit": EnvWrapper(
        "gymnasium.wrappers.TimeLimit", "truncate episodes at max_episode_steps"
    ),
}

ALE_MAX_FRAMES = 108_000  # ALE's episode limit (Machado et al. 2018): 30 min of play at 60 Hz
ALE_STICKY = 0.25  # sticky actions of ALE/*-v5 (Machado et al. 2018); *NoFrameskip-v4 has none


def atari_spec(env_id: str, *, frame_stack: int = 4, **env_kwargs: Any) -> dict:
    """The Atari env spec: SB3's ``AtariWrapper`` as RL Zoo's preset uses it, playing whole games.

    What the spec records is the evaluation env every client rebuilds: noop starts (up to 30),
    frame skip 4 with max-pool, FIRE on reset and after each lost life where the game has FIRE,
    84x84 grayscale, ``frame_stack`` frames stacked first-axis with zeros before the first frame
    (what RL Zoo's ``VecFrameStack`` gives, transposed as SB3 feeds a CNN), returns unclipped,
    episodes ending at game over or ALE's 108,000 frames. Training builds the same chain with a
    life loss ending the episode (``make_env(spec, training=True)``) and clips rewards itself.

    The env's own frame skip is off whatever the id registers (``Pong-v4`` draws 2..4); sticky
    actions follow the id: 0.25 for ``ALE/*-v5``, the registered value otherwise (0 for ``*-v4``).
    """
    kwargs: dict[str, Any] = {"frameskip": 1, "max_num_frames_per_episode": ALE_MAX_FRAMES}
    if env_id.startswith("ALE/"):
        kwargs["repeat_action_probability"] = ALE_STICKY
    kwargs.update(env_kwargs)
    return {
        "id": env_id,
        "kwargs": kwargs,
        "wrappers": [
            {
                "name": "atari",
                "kwargs": {
                    "noop_max": 30,
                    "frame_skip": 4,
                    "screen_size": 84,
                    "terminal_on_life_loss": False,
                    "clip_reward": False,
                },
            },
            {"name": "after_life_loss", "kwargs": {}},
            {"name": "reshape_observation", "kwargs": {"shape": [84, 84]}},
            {"name": "frame_stack", "kwargs": {"stack_size": frame_stack, "padding_type": "zero"}},
        ],
    }


def training_spec(spec: dict) -> dict:
    """The chain training runs for ``spec``: each wrapper's training kwargs, the ones training
    leaves out dropped (for the Atari spec: a life loss ends the episode, no FIRE after it)."""
    spec = validate_env_spec(spec)
    wrappers = []
    for w in spec["wrappers"]:
        training = WRAPPERS[w["name"]].training
        if training is not None:
            wrappers.append({"name": w["name"], "kwargs": {**w["kwargs"], **training}})
    return {**spec, "wrappers": wrappers}


def playable_spec(spec: dict) -> dict:
    """``spec`` as the evaluation env plays it. An Atari spec of the earlier form (gymnasium's
    ``AtariPreprocessing``, recorded before SEERL used SB3's wrappers) gets FIRE after reset and
    after each lost life, so its greedy policies do not stall; its observations are unchanged."""
    spec = validate_env_spec(spec)
    names = [w["name"] for w in spec["wrappers"]]
    if "atari_preprocessing" in names and "after_life_loss" not in names:
        at = names.index("atari_preprocessing") + 1
        fire = {"name": "after_life_loss", "kwargs": {"on_reset": True}}
        spec["wrappers"].insert(at, fire)
    return spec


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


ATARI_EXTRA = (
    "Atari envs need the 'atari' extra: pip install 'seerl[atari]' (ale-py, opencv-python-headless)"
)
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


def make_env(
    spec: dict,
    *,
    render_mode: str | None = None,
    training: bool = False,
    monitor: Callable[[Any], Any] | None = None,
):
    """Build the gymnasium env of ``spec`` (ale-py's ids included): the evaluation env every
    client plays (:func:`playable_spec`), or with ``training`` the chain training runs
    (:func:`training_spec`). A ``ValueError`` when the id is unknown (naming the nearest one),
    a wrapper's package is missing, or the env cannot be made.

    Args:
        monitor: wraps the env where training records its episodes (SB3's ``Monitor``): inside
            the first wrapper whose record says so (the Atari one: whole games, unclipped, as
            SB3's ``make_atari_env``), else around the whole env.
    """
    import gymnasium as gym

    spec = training_spec(spec) if training else playable_spec(spec)
    registered = env_spec_of(spec["id"])
    if "mujoco" in str(registered.entry_point):
        quiet_mujoco()
    for w in spec["wrappers"]:
        for module in WRAPPERS[w["name"]].modules:
            if importlib.util.find_spec(module) is None:
                raise ValueError(f"env wrapper {w['name']!r} needs {module!r}: {ATARI_EXTRA}")
    kwargs = dict(spec["kwargs"])
    if render_mode is not None:
        kwargs["render_mode"] = render_mode
    try:
        env = gym.make(spec["id"], **kwargs)
    except gym.error.Error as exc:
        raise ValueError(f"cannot make env {spec['id']!r}: {exc}") from exc
    for w in spec["wrappers"]:
        record = WRAPPERS[w["name"]]
        if monitor is not None and record.monitor_inside:
            env, monitor = monitor(env), None
        wrapper_kwargs = dict(w["kwargs"])
        for key in record.tuple_kwargs:
            if isinstance(wrapper_kwargs.get(key), list):
                wrapper_kwargs[key] = tuple(wrapper_kwargs[key])
        env = _resolve(record.path)(env, **wrapper_kwargs)
    return env if monitor is None else monitor(env)
