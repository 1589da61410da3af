"""RL Zoo's tuned hyperparameters (``rl_zoo3/hyperparams/{algo}.yml``) per env id, as settings.

The files are read from the installed ``rl_zoo3`` package (located, not imported: importing it pulls
in its training stack) with ``yaml.safe_load``. :func:`find_entry` picks the entry of an env id the
way RL Zoo does (the id itself, else the generic ``atari`` entry for Atari envs) and, when the zoo
lists the env only under another version (``Hopper-v5`` -> ``Hopper-v4``), that entry, saying so.
The zoo's ``default`` entry (a policy name and a budget, i.e. SB3's defaults) is not used: an env
without an entry gets the project's family preset instead (``trainer.presets.resolve``).

:func:`translate` maps every key of an entry onto what the trainer accepts; a key is either mapped,
ignored with a recorded reason (:data:`IGNORED`), or refused with a message naming the key and its
value. ``docs/presets.md`` has the table.
"""

from __future__ import annotations

import functools
import importlib.util
import re
from collections.abc import Callable, Collection
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from trainer.learners.record import ACTIVATION_FNS, OPTIMIZERS
from trainer.presets.literals import parse_literal
from trainer.schedule import parse_schedule

ZOO_ALGOS = ("a2c", "ppo", "trpo", "sac", "td3", "ddpg", "dqn", "qrdqn")
ATARI_ENTRY = "atari"
POLICIES = ("MlpPolicy", "CnnPolicy")  # the policies the exporter turns into served heads
SCHEDULED = ("clip_range", "clip_range_vf")  # besides learning_rate; RL Zoo's lin_ keys
NOISE_TYPES = ("normal", "ornstein-uhlenbeck")

# RL Zoo's Python names in policy_kwargs -> the JSON names trainer.learners.registry.sb3_kwargs resolves
# (ACTIVATION_FNS, OPTIMIZERS) to torch classes.
_ACTIVATIONS = {cls: name for name, cls in ACTIVATION_FNS.items()}  # "ReLU" -> "relu"
_TORCH_OPTIMIZERS = [name for name, path in OPTIMIZERS.items() if path.startswith("torch.optim.")]
_PREFIXES = {
    "activation": ("nn", "th.nn", "torch.nn"),
    "optimizer": ("optim", "th.optim", "torch.optim"),
}
POLICY_NAMES: dict[str, str] = {
    **{
        f"{pre}.{cls}": name
        for pre in _PREFIXES["activation"]
        for cls, name in _ACTIVATIONS.items()
    },
    **{f"{pre}.{name}": name for pre in _PREFIXES["optimizer"] for name in _TORCH_OPTIMIZERS},
    "RMSpropTFLike": "RMSpropTFLike",
    "stable_baselines3.common.sb2_compat.rmsprop_tf_like.RMSpropTFLike": "RMSpropTFLike",
}

_GSDE = (
    "gSDE (state-dependent exploration) has no served head: the policy keeps SB3's "
    "state-independent Gaussian"
)
IGNORED: dict[str, str] = {
    "n_timesteps": "RL Zoo's training budget, informational: the run's T is --timesteps",
    "use_sde": _GSDE,
    "sde_sample_freq": _GSDE,
    "use_sde_at_warmup": _GSDE,
    "callback": "RL Zoo's training callbacks are not run: the SEERL callback drives Eq. 1 and the "
    "snapshots",
}
_REPLAY = "the trainer keeps SB3's standard replay buffer (saved with each snapshot)"
REFUSED: dict[str, str] = {"replay_buffer_class": _REPLAY, "replay_buffer_kwargs": _REPLAY}
ATARI_WRAPPERS = ("stable_baselines3.common.atari_wrappers.AtariWrapper",)


@dataclass(frozen=True)
class ZooEntry:
    """One entry of ``hyperparams/{algo}.yml`` and why it was picked for ``env_id``."""

    algo: str
    key: str  # the entry's name in the file: an env id or "atari"
    env_id: str  # the env id asked for
    values: dict  # the entry as yaml.safe_load gives it

    @property
    def source(self) -> str:
        """``rl_zoo3 hyperparams/sac.yml: Hopper-v4`` (``... (for Hopper-v5)`` if another id's)."""
        text = f"rl_zoo3 hyperparams/{self.algo}.yml: {self.key}"
        return text if self.key in (self.env_id, ATARI_ENTRY) else f"{text} (for {self.env_id})"

    @property
    def note(self) -> str | None:
        """A line for the log when the entry is another version's (the generic Atari entry is RL
        Zoo's own rule: its source says so)."""
        if self.key in (self.env_id, ATARI_ENTRY):
            return None
        return (
            f"rl_zoo3 hyperparams/{self.algo}.yml lists {self.key}, not {self.env_id}: using the "
            f"{self.key} entry"
        )


@dataclass(frozen=True)
class Setting:
    """One trainer setting taken from a zoo entry (or a zoo key left out, with the reason)."""

    key: str  # trainer setting (TrainConfig field or SB3 kwarg); the zoo key when ignored
    value: Any  # JSON form
    source: str
    ignored: str | None = None  # why the zoo key is not used


def hyperparams_dir() -> Path:
    """``rl_zoo3/hyperparams`` of the installed package, found without importing it."""
    spec = importlib.util.find_spec("rl_zoo3")
    if spec is None or not spec.submodule_search_locations:
        raise ValueError(
            "the hyperparameter presets come from RL Zoo's files: pip install rl-zoo3 "
            "(a dependency of seerl)"
        )
    return Path(next(iter(spec.submodule_search_locations))) / "hyperparams"


@functools.cache
def load_file(algo: str) -> dict[str, dict]:
    """``hyperparams/{algo}.yml`` as ``{entry: {key: value}}`` (``yaml.safe_load``)."""
    import yaml

    path = hyperparams_dir() / f"{algo}.yml"
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f"cannot read RL Zoo's {path}: {exc}") from exc
    if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
        raise ValueError(f"{path}: expected a mapping of env ids to hyperparameter tables")
    return data


_VERSIONED = re.compile(r"^(?P<name>.+)-v(?P<version>\d+)$")


def find_entry(env_id: str, algo: str, family: str) -> ZooEntry | None:
    """The zoo entry ``env_id`` trains with under ``algo``, or None (no file, no entry)."""
    if algo not in ZOO_ALGOS:
        return None
    table = load_file(algo)
    if env_id in table:
        return ZooEntry(algo, env_id, env_id, table[env_id])
    if family == "atari" and ATARI_ENTRY in table:
        return ZooEntry(algo, ATARI_ENTRY, env_id, table[ATARI_ENTRY])
    match = _VERSIONED.match(env_id)
    if match is None:
        return None
    # The same env under another version: the nearest one (the newer on a tie).
    wanted = int(match["version"])
    others = [
        (abs(int(m["version"]) - wanted), -int(m["version"]), key)
        for key in table
        if (m := _VERSIONED.match(key)) is not None and m["name"] == match["name"]
    ]
    if not others:
        return None
    key = min(others)[2]
    return ZooEntry(algo, key, env_id, table[key])


def refused(entry: ZooEntry, key: str, value: Any, reason: str) -> ValueError:
    return ValueError(f"{entry.source}: {key}={value!r} is not supported: {reason}")


Translator = Callable[[ZooEntry, str, Any, str], dict[str, Any]]


def _learning_rate(entry: ZooEntry, key: str, value: Any, family: str) -> dict[str, Any]:
    # lin_<a>: a is alpha_0 of Eq. 1 for SEERL runs; plain and B1 runs keep the linear decay.
    schedule, alpha0 = parse_schedule(value, what=f"{entry.source}: {key}")
    return {"alpha0": alpha0, "lr_schedule": schedule}


def _scheduled(entry: ZooEntry, key: str, value: Any, family: str) -> dict[str, Any]:
    parse_schedule(value, what=f"{entry.source}: {key}")  # kept as written, resolved per run
    return {key: value}


def _normalize(entry: ZooEntry, key: str, value: Any, family: str) -> dict[str, Any]:
    # RL Zoo: true -> VecNormalize() with its defaults (observations and rewards); a string or a
    # table -> VecNormalize(**kwargs).
    if isinstance(value, bool):
        return {"normalize": value, "normalize_reward": value}
    kwargs = (
        parse_literal(value, what=f"{entry.source}: {key}") if isinstance(value, str) else value
    )
    if not isinstance(kwargs, dict) or set(kwargs) - {"norm_obs", "norm_reward"}:
        raise refused(
            entry, key, value, "expected true/false or {'norm_obs': .., 'norm_reward': ..}"
        )
    norm_obs, norm_reward = (
        bool(kwargs.get("norm_obs", True)),
        bool(kwargs.get("norm_reward", True)),
    )
    if norm_reward and not norm_obs:
        raise refused(
            entry, key, value, "the trainer normalises rewards only together with observations"
        )
    return {"normalize": norm_obs, "normalize_reward": norm_obs and norm_reward}


def _n_envs(entry: ZooEntry, key: str, value: Any, family: str) -> dict[str, Any]:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise refused(entry, key, value, "expected a positive integer")
    return {"n_envs": value}


def _policy(entry: ZooEntry, key: str, value: Any, family: str) -> dict[str, Any]:
    if value not in POLICIES:
        raise refused(entry, key, value, f"the trainer's policies are {list(POLICIES)}")
    return {"policy": value}


def _frame_stack(entry: ZooEntry, key: str, value: Any, family: str) -> dict[str, Any]:
    if family != "atari":
        raise refused(entry, key, value, "frame stacking is part of the Atari env spec only")
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise refused(entry, key, value, "expected a positive integer")
    return {"frame_stack": value}


def _env_wrapper(entry: ZooEntry, key: str, value: Any, family: str) -> dict[str, Any]:
    # A wrapper is "module.Class" or {"module.Class": {kwargs}}; a list applies them in order.
    wrappers = value if isinstance(value, list) else [value]
    for wrapper in wrappers:
        name = wrapper if isinstance(wrapper, str) else None
        if name not in ATARI_WRAPPERS or family != "atari":
            raise refused(
                entry,
                key,
                value,
                "the trainer builds envs from seerl.envspec specs; of RL Zoo's wrappers it maps "
                "only AtariWrapper (without arguments, on Atari envs) to its Atari env spec",
            )
    # AtariWrapper = noop starts, frame skip 4, life loss ends the episode, FIRE on reset,
    # 84x84 grayscale, reward clipping: the Atari env spec (seerl.envspec.atari_spec) holds SB3's
    # AtariWrapper, whose training chain ends episodes at a life loss; training clips rewards.
    return {"clip_reward": True}


def _noise_type(entry: ZooEntry, key: str, value: Any, family: str) -> dict[str, Any]:
    kind = str(value).strip()
    if kind not in NOISE_TYPES:
        raise refused(entry, key, value, f"the trainer's action noises are {list(NOISE_TYPES)}")
    sigma = entry.values.get("noise_std")
    if isinstance(sigma, bool) or not isinstance(sigma, (int, float)):
        raise refused(entry, key, value, f"expected a number noise_std beside it, got {sigma!r}")
    return {"action_noise_type": kind, "action_noise_sigma": float(sigma)}


def _noise_std(entry: ZooEntry, key: str, value: Any, family: str) -> dict[str, Any]:
    return {}  # read together with noise_type (RL Zoo ignores it without one, and so do we)


def _policy_kwargs(entry: ZooEntry, key: str, value: Any, family: str) -> dict[str, Any]:
    kwargs = (
        parse_literal(value, names=POLICY_NAMES, what=f"{entry.source}: {key}")
        if isinstance(value, str)
        else value
    )
    if not isinstance(kwargs, dict):
        raise refused(entry, key, value, "expected dict(...)")
    return {"policy_kwargs": kwargs}


TRANSLATORS: dict[str, Translator] = {
    "learning_rate": _learning_rate,
    **dict.fromkeys(SCHEDULED, _scheduled),
    "normalize": _normalize,
    "n_envs": _n_envs,
    "policy": _policy,
    "frame_stack": _frame_stack,
    "env_wrapper": _env_wrapper,
    "noise_type": _noise_type,
    "noise_std": _noise_std,
    "policy_kwargs": _policy_kwargs,
}


def translate(entry: ZooEntry, *, family: str, known: Collection[str]) -> list[Setting]:
    """Every key of ``entry`` as trainer settings; ``known``: the learner's constructor arguments,
    which pass through unchanged. A ValueError for a key the trainer cannot honour."""
    settings: list[Setting] = []
    for key, value in entry.values.items():
        if key in IGNORED:
            settings.append(Setting(key, value, entry.source, ignored=IGNORED[key]))
            continue
        if key == "noise_std" and "noise_type" not in entry.values:
            reason = "RL Zoo uses noise_std only together with noise_type"
            settings.append(Setting(key, value, entry.source, ignored=reason))
            continue
        if key in REFUSED:
            raise refused(entry, key, value, REFUSED[key])
        translator = TRANSLATORS.get(key)
        if translator is None:
            if key not in known:
                raise refused(entry, key, value, f"not a {entry.algo} hyperparameter of SB3")
            settings.append(Setting(key, value, entry.source))
            continue
        for name, mapped in translator(entry, key, value, family).items():
            # A setting under another name says which zoo key it came from.
            source = entry.source if name == key else f"{entry.source} ({key}: {value!r})"
            settings.append(Setting(name, mapped, source))
    return settings
