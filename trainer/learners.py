"""The base learners: a small registry over Stable-Baselines3 and sb3-contrib.

Each :class:`AlgoSpec` says what the rest of the trainer needs to know about one learner: its SB3
class, which action spaces it fits, its default peak rate ``lr_max`` (alpha_0 of Eq. 1, RL Zoo's
usual rate) and whether it learns on-policy (rollouts) or off-policy (a replay buffer). Learners SB3
lacks (Rainbow DQN, ACER, ACKTR) join the registry with a class of the same interface.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sb3_contrib import QRDQN, TRPO
from stable_baselines3 import A2C, DDPG, DQN, PPO, SAC, TD3

from trainer.algos import EXTRA_ALGOS


@dataclass(frozen=True)
class AlgoSpec:
    """One base learner."""

    name: str  # registry key, lower case
    cls: type[Any]  # the SB3 algorithm class
    discrete: bool  # fits Discrete action spaces
    box: bool  # fits Box action spaces
    lr_max: float  # default alpha_0 of Eq. 1 (RL Zoo's usual learning rate)
    on_policy: bool  # rollouts (A2C/PPO/TRPO) rather than a replay buffer
    head: str  # seerl.policies head type of its exported policy
    cycles_trust_region: bool = False  # TRPO: also cycle target_kl with the cosine shape
    # `seerl import` (trainer/sb3_zip.py): entries of an SB3 zip's ``data`` that tell this learner
    # from the others saving the same policy class: "key" present, "key=JSON" equal to the value,
    # "a.b" looks inside the entry a (A2C, PPO, TRPO and ACKTR all save an ActorCriticPolicy)
    zip_markers: tuple[str, ...] = ()

    @property
    def off_policy(self) -> bool:
        return not self.on_policy


ALGOS: dict[str, AlgoSpec] = {
    "a2c": AlgoSpec("a2c", A2C, True, True, 7e-4, True, "categorical|gaussian"),
    "ppo": AlgoSpec(
        "ppo", PPO, True, True, 3e-4, True, "categorical|gaussian",
        zip_markers=("n_epochs", "clip_range"),
    ),
    "trpo": AlgoSpec(
        "trpo", TRPO, True, True, 1e-3, True, "categorical|gaussian", True,
        zip_markers=("cg_max_steps", "line_search_shrinking_factor"),
    ),
    "sac": AlgoSpec("sac", SAC, False, True, 3e-4, False, "squashed_gaussian"),
    "td3": AlgoSpec("td3", TD3, False, True, 1e-3, False, "deterministic"),
    # DDPG saves what TD3 saves; its constructor fixes these three (SB3's ddpg.py)
    "ddpg": AlgoSpec(
        "ddpg", DDPG, False, True, 1e-3, False, "deterministic",
        zip_markers=("policy_delay=1", "target_noise_clip=0.0", "policy_kwargs.n_critics=1"),
    ),
    "dqn": AlgoSpec("dqn", DQN, True, False, 1e-4, False, "qvalues"),
    "qrdqn": AlgoSpec("qrdqn", QRDQN, True, False, 5e-5, False, "qvalues"),
}  # fmt: skip
ALGOS.update({name: AlgoSpec(**fields) for name, fields in EXTRA_ALGOS.items()})


def get_algo(algo: str) -> AlgoSpec:
    """The registry entry of ``algo`` (case-insensitive), or a ValueError naming the choices."""
    spec = ALGOS.get(str(algo).lower())
    if spec is None:
        raise ValueError(f"unknown algorithm {algo!r}; choose from {sorted(ALGOS)}")
    return spec


def action_space_kind(action_space: Any) -> str:
    """'discrete' or 'box' for a gymnasium space (or a seerl.spaces one)."""
    kind = type(action_space).__name__.lower()
    if "discrete" in kind and "multi" not in kind:
        return "discrete"
    if "box" in kind:
        return "box"
    raise ValueError(
        f"unsupported action space {action_space!r}: SEERL trains on Discrete and Box actions"
    )


def check_algo_fits(algo: str, action_space: Any) -> AlgoSpec:
    """Raise ValueError unless ``algo`` can act in ``action_space``; return its spec."""
    spec = get_algo(algo)
    kind = action_space_kind(action_space)
    if (kind == "discrete" and not spec.discrete) or (kind == "box" and not spec.box):
        fitting = sorted(
            n for n, s in ALGOS.items() if (s.discrete if kind == "discrete" else s.box)
        )
        raise ValueError(
            f"algorithm {spec.name!r} does not fit a {kind} action space; "
            f"algorithms for {kind} actions: {fitting}"
        )
    return spec


DEFAULT_EXPLORATION_SIGMA = 0.1  # TD3/DDPG without Gaussian action noise ([-1, 1] action units)


def exploration_sigma(model: Any) -> float:
    """The Gaussian exploration sigma of a TD3/DDPG model, in SB3's [-1, 1] action units.

    The one place this is read: the exported deterministic head (``exploration_sigma``), the KL of
    selection and its log pi all use it, so bundle and selection agree. SB3 wraps the configured
    noise in a ``VectorizedActionNoise`` (one copy per env) when n_envs > 1; the sigma is the
    wrapped noise's. The bundle's head holds one sigma, so a per-dimension sigma is averaged (the
    trainer configures one scalar for every dimension). A model without action noise (or with
    noise that has no sigma) gets ``DEFAULT_EXPLORATION_SIGMA``.
    """
    import numpy as np

    noise = getattr(model, "action_noise", None)
    noise = getattr(noise, "base_noise", noise)  # VectorizedActionNoise -> the configured noise
    sigma = getattr(noise, "_sigma", None)
    if sigma is None:
        return DEFAULT_EXPLORATION_SIGMA
    sigma = np.asarray(sigma, dtype=np.float64).reshape(-1)
    if sigma.size == 0 or not np.isfinite(sigma).all() or (sigma <= 0).any():
        raise ValueError(f"the action noise sigma must be finite and > 0; got {sigma.tolist()}")
    return float(sigma.mean())


# JSON names of policy_kwargs classes -> torch / SB3 classes (RL Zoo's nn.ReLU etc. are read into
# these names by trainer.zoo).
ACTIVATION_FNS = {
    "tanh": "Tanh",
    "relu": "ReLU",
    "elu": "ELU",
    "leaky_relu": "LeakyReLU",
    "gelu": "GELU",
    "silu": "SiLU",
    "selu": "SELU",
}
OPTIMIZERS = {
    "Adam": "torch.optim.Adam",
    "AdamW": "torch.optim.AdamW",
    "RMSprop": "torch.optim.RMSprop",
    "SGD": "torch.optim.SGD",
    "RMSpropTFLike": "stable_baselines3.common.sb2_compat.rmsprop_tf_like.RMSpropTFLike",
}


def _import(path: str) -> type:
    import importlib

    module, _, name = path.rpartition(".")
    return getattr(importlib.import_module(module), name)


def sb3_kwargs(
    hyperparameters: dict, *, algo: str, action_space: Any, usual_schedules: bool = False
) -> dict:
    """JSON hyperparameters -> SB3 constructor kwargs (class names to classes, noise, schedules).

    ``clip_range``/``clip_range_vf`` written as RL Zoo's ``lin_<x>`` decay linearly when
    ``usual_schedules`` (plain and B1 runs), else stay at ``x`` (SEERL cycles only the rate).
    """
    import numpy as np
    from torch import nn

    from trainer.schedule import scheduled_setting

    kwargs = dict(hyperparameters)
    policy_kwargs = dict(kwargs.pop("policy_kwargs", None) or {})
    act = policy_kwargs.get("activation_fn")
    if isinstance(act, str):
        if act.lower() not in ACTIVATION_FNS:
            raise ValueError(f"unknown activation_fn {act!r}; choose from {sorted(ACTIVATION_FNS)}")
        policy_kwargs["activation_fn"] = getattr(nn, ACTIVATION_FNS[act.lower()])
    optimizer = policy_kwargs.get("optimizer_class")
    if isinstance(optimizer, str):
        if optimizer not in OPTIMIZERS:
            raise ValueError(
                f"unknown optimizer_class {optimizer!r}; choose from {sorted(OPTIMIZERS)}"
            )
        policy_kwargs["optimizer_class"] = _import(OPTIMIZERS[optimizer])
    if policy_kwargs:
        kwargs["policy_kwargs"] = policy_kwargs
    for key in ("clip_range", "clip_range_vf"):
        if isinstance(kwargs.get(key), str):
            kwargs[key] = scheduled_setting(kwargs[key], what=key, usual=usual_schedules)
    if isinstance(kwargs.get("train_freq"), list):
        kwargs["train_freq"] = tuple(kwargs["train_freq"])  # JSON [1, "episode"]
    sigma = kwargs.pop("action_noise_sigma", None)
    noise_type = kwargs.pop("action_noise_type", None) or "normal"
    if sigma is not None and algo in ("td3", "ddpg"):
        from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

        noises = {"normal": NormalActionNoise, "ornstein-uhlenbeck": OrnsteinUhlenbeckActionNoise}
        if noise_type not in noises:
            raise ValueError(
                f"unknown action_noise_type {noise_type!r}; choose from {list(noises)}"
            )
        d = int(np.prod(action_space.shape))
        # SB3 acts in [-1, 1] (scaled) space, so sigma is a fraction of the half-range.
        kwargs["action_noise"] = noises[noise_type](np.zeros(d), float(sigma) * np.ones(d))
    return kwargs
