"""Real-format bundles for real envs, with random weights (until trained ones ship in seerl/bundles).

The env spec and spaces come from the env itself (``seerl.envspec``), so a client that rebuilds
the env from the manifest gets exactly these spaces.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from seerl.bundle_write import write_bundle
from seerl.envspec import atari_spec, make_env, plain_spec
from seerl.policies import MemberPolicy, PolicySpec
from seerl.spaces import space_from_json, space_to_json

# The Atari spec SEERL recorded before it used SB3's wrappers (gymnasium's AtariPreprocessing):
# bundles that carry it must still load and play.
EARLIER_ATARI_SPEC = {
    "id": "BreakoutNoFrameskip-v4",
    "kwargs": {"frameskip": 1},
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
        {"name": "frame_stack", "kwargs": {"stack_size": 4}},
    ],
}
_CNN = {
    "features": {"type": "nature_cnn", "features_dim": 32},
    "image_scale": 255.0,
    "trunk": {"hidden": [], "activation": "relu"},
    "head": {"type": "categorical"},
}

ENV_CASES = {
    # name: (env spec, policy spec, default strategy)
    "pendulum": (
        plain_spec("Pendulum-v1"),
        {
            "features": {"type": "flatten"},
            "trunk": {"hidden": [32, 32], "activation": "relu"},
            "head": {"type": "squashed_gaussian", "log_std_min": -20.0, "log_std_max": 2.0},
        },
        "average",
    ),
    "cartpole": (
        plain_spec("CartPole-v1"),
        {
            "features": {"type": "flatten"},
            "trunk": {"hidden": [16], "activation": "tanh"},
            "head": {"type": "categorical"},
        },
        "majority_vote",
    ),
    "pong": (atari_spec("ALE/Pong-v5"), _CNN, "majority_vote"),
    "breakout-earlier-spec": (EARLIER_ATARI_SPEC, _CNN, "majority_vote"),
}


def make_env_bundle(
    out: Path,
    case: str,
    *,
    m_total: int = 5,
    selected: tuple[int, ...] = (2, 3, 4),
    seed: int = 0,
    weight_scale: float = 1.0,
) -> Path:
    """A bundle of ``m_total`` random members for the env of ``case``; ``selected`` marked.

    ``weight_scale`` multiplies the last layer's weights (larger: members disagree more).
    """
    env_spec, policy_spec, default_strategy = ENV_CASES[case]
    env = make_env(env_spec)
    obs_json, action_json = space_to_json(env.observation_space), space_to_json(env.action_space)
    env.close()
    obs_space, action_space = space_from_json(obs_json), space_from_json(action_json)
    members = {}
    for k in range(m_total):
        torch.manual_seed(seed * 1000 + k)
        policy = MemberPolicy(PolicySpec.from_json(policy_spec), obs_space, action_space)
        state = {name: t.clone() for name, t in policy.state_dict().items()}
        for name in state:
            if name.startswith("head.") and name.endswith("weight"):
                state[name] *= weight_scale
        members[k] = state
    weights = np.zeros(m_total)
    weights[list(selected)] = (
        np.linspace(1.0, 2.0, len(selected)) / np.linspace(1.0, 2.0, len(selected)).sum()
    )
    records = [
        {
            "index": k,
            "cycle": k + 1,
            "step": (k + 1) * 1000,
            "train_return": float(-100 + 10 * k),
            "weight": float(weights[k]),
            "selected": k in selected,
        }
        for k in range(m_total)
    ]
    manifest = {
        "env": env_spec,
        "observation_space": obs_json,
        "action_space": action_json,
        "algorithm": {"name": "random", "hyperparameters": {}},
        "policy": policy_spec,
        "members": records,
        "selection": {"selector": "test", "chosen": list(selected)},
        "default_strategy": default_strategy,
    }
    kl = np.abs(np.subtract.outer(np.arange(m_total), np.arange(m_total))) * 0.1
    selection = {"w": weights.tolist(), "chosen": list(selected), "kl_mean": kl.tolist()}
    return write_bundle(out, manifest, members, selection=selection)
