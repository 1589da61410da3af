"""The paper's base learners that Stable-Baselines3 lacks, with SB3's algorithm interface:
Rainbow DQN (Hessel et al. 2018), ACER (Wang et al. 2017) and ACKTR (Wu et al. 2017).

What the trainer's registries need (``trainer.learners.ALGOS``,
``trainer.export``, ``trainer.error_terms``, ``trainer.presets``):

- :data:`EXTRA_ALGOS`: the fields of one ``AlgoSpec`` per learner;
- ``EXTRA_EXPORTERS`` (``trainer.algos.export``): ``model -> (policy spec, tensors)`` in
  ``seerl.policies`` naming;
- each learner's ``selection_terms(batch, gamma, seed)`` (formulas in ``trainer.algos.evaluate``):
  what ``trainer.error_terms.evaluate_snapshot`` calls for selection;
- :data:`EXTRA_PRESETS`: hyperparameter presets keyed by (algo, env family).
"""

from __future__ import annotations

import importlib
from typing import Any

from trainer.algos.acer import ACER
from trainer.algos.acktr import ACKTR
from trainer.algos.rainbow import Rainbow

EXTRA_ALGOS: dict[str, dict] = {
    # head: "dueling" (two streams, any atoms); without dueling "c51" (atoms > 1) or "qvalues"
    "rainbow": dict(
        name="rainbow", cls=Rainbow, discrete=True, box=False, lr_max=6.25e-5,
        on_policy=False, head="dueling|c51|qvalues",
    ),
    # off-policy for the trainer: it keeps a replay buffer (saved with the snapshot)
    "acer": dict(
        name="acer", cls=ACER, discrete=True, box=False, lr_max=7e-4,
        on_policy=False, head="categorical",
    ),
    # lr_max is K-FAC's eta_max (Wu et al. 2017 / Baselines: 0.25)
    "acktr": dict(
        name="acktr", cls=ACKTR, discrete=True, box=True, lr_max=0.25,
        on_policy=True, head="categorical|gaussian", zip_markers=("vf_fisher_coef",),
    ),
}  # fmt: skip

# Exporters are imported lazily (PEP 562): trainer.algos.export imports
# trainer.export -> trainer.learners, which imports this package to register the learners.
_LAZY = {
    "export_rainbow": "export",
    "export_acer": "export",
    "export_acktr": "export",
    "EXTRA_EXPORTERS": "export",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(f"trainer.algos.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


_ATARI = {"policy": "CnnPolicy", "clip_reward": True}

EXTRA_PRESETS: dict[tuple[str, str], dict] = {
    # CartPole/Acrobot: returns within [-100, 100] at gamma = 0.99
    ("rainbow", "classic"): {
        "n_envs": 1,
        "buffer_size": 100_000,
        "learning_starts": 1_000,
        "batch_size": 64,
        "train_freq": 1,
        "gradient_steps": 1,
        "target_update_interval": 500,
        "multi_step": 3,
        "atoms": 51,
        "v_min": -100.0,
        "v_max": 100.0,
        "sigma0": 0.5,
        "alpha": 0.5,
        "beta0": 0.4,
        "lr_max": 1e-3,
        "policy_kwargs": {"net_arch": [128, 128]},
    },
    # Data-efficient Rainbow (van Hasselt et al. 2019, Table 1) for Atari-100k. Deviation: the
    # Nature CNN (the only exportable conv stack) instead of DER's two-layer conv net.
    ("rainbow", "atari"): {
        **_ATARI,
        "n_envs": 1,
        "buffer_size": 100_000,
        "learning_starts": 1_600,
        "batch_size": 32,
        "train_freq": 1,
        "gradient_steps": 1,
        "target_update_interval": 2_000,
        "multi_step": 20,
        "atoms": 51,
        "v_min": -10.0,
        "v_max": 10.0,
        "sigma0": 0.1,
        "alpha": 0.5,
        "beta0": 0.4,
        "adam_eps": 1.5e-4,
        "max_grad_norm": 10.0,
        "lr_max": 1e-4,
        "policy_kwargs": {"net_arch": [256]},
    },
    ("acer", "classic"): {
        "n_envs": 4,
        "n_steps": 20,
        "buffer_size": 20_000,
        "replay_start": 1_000,
        "replay_ratio": 4.0,
        "ent_coef": 0.01,
        "lr_max": 7e-4,
    },
    ("acer", "atari"): {  # Wang et al. 2017 / Baselines: 16 envs x 20 steps, 50k replay
        **_ATARI,
        "n_envs": 16,
        "n_steps": 20,
        "buffer_size": 50_000,
        "replay_start": 10_000,
        "replay_ratio": 4.0,
        "lr_max": 7e-4,
    },
    ("acktr", "classic"): {"n_envs": 4, "n_steps": 20, "ent_coef": 0.01, "lr_max": 0.25},
    ("acktr", "atari"): {**_ATARI, "n_envs": 16, "n_steps": 20, "ent_coef": 0.01, "lr_max": 0.25},
}

__all__ = [
    "ACER",
    "ACKTR",
    "EXTRA_ALGOS",
    "EXTRA_EXPORTERS",
    "EXTRA_PRESETS",
    "Rainbow",
    "export_acer",
    "export_acktr",
    "export_rainbow",
]
