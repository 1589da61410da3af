"""The training configuration: one typed dataclass, written to ``RUN_DIR/config.json``."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from seerl import __version__
from seerl.atomic import write_json_atomic
from seerl.lr_schedule import with_alpha0
from seerl.rundir import CONFIG_FILE

# The names config.json's "baseline" takes; what each one is and does: trainer.training.baselines.
SEERL = "none"
INDEPENDENT = "independent"  # B1 (and a grid's plain learner)
MIXED = "mixed"  # B2
RANDOM_PERTURBATION = "random-perturbation"  # B3
CYCLIC_GRADIENT_NOISE = "cyclic-gradient-noise"  # the ablation of B3's idea on SEERL's rate
IMPORTED = "imported"  # seerl import's run directory: nothing trained here


@dataclass(frozen=True)
class TrainRequest:
    """What a user asks of one training run, before any preset: ``seerl train``'s flags, a grid
    cell's ``[train]`` table, or a script's keywords. ``trainer.training.train.resolve_config``
    turns it into a validated :class:`TrainConfig`.

    ``cycles`` None: 5; ``members`` None: min(3, cycles). ``baseline="mixed"`` (B2) takes its
    learners from ``algos``. ``eval_episodes``, ``decide_episodes``, ``confirm_episodes``:
    episodes that measure each snapshot, decide between candidates and confirm the winner (None:
    the env family's defaults; 0: none). ``settings`` (a grid's) lie under ``layers``
    (``[("--config F", {...}), ("--set", {...})]``), and ``alpha0`` / ``n_envs`` on top.
    """

    env_id: str
    algo: str | None
    timesteps: int
    cycles: int | None = None
    alpha0: float | None = None
    members: int | None = None
    seed: int = 0
    n_envs: int | None = None
    baseline: str = SEERL
    selector: str = "eval-return"
    eval_episodes: int | None = None
    decide_episodes: int | None = None
    confirm_episodes: int | None = None
    settings: dict | None = None
    layers: tuple[tuple[str, dict], ...] = ()
    tensorboard: bool = False
    progress_bar: bool = True
    algos: str | None = None

    def setting_layers(self) -> list[tuple[str, dict]]:
        """The user's settings as source-labelled layers, later wins: the grid's ``settings``,
        ``--config``, ``--set``, then the ``--alpha0`` and ``--n-envs`` flags."""
        flags: list[tuple[str, dict[str, Any]]] = [
            ("--alpha0", {"alpha0": self.alpha0}),
            ("--n-envs", {"n_envs": self.n_envs}),
        ]
        return [
            *([("settings", self.settings)] if self.settings else []),
            *self.layers,
            *[layer for layer in flags if None not in layer[1].values()],
        ]

    def episodes(self) -> dict[str, int | None]:
        """The measuring, deciding and confirming episodes, as TrainConfig's fields."""
        return {
            "eval_episodes": self.eval_episodes,
            "decide_episodes": self.decide_episodes,
            "confirm_episodes": self.confirm_episodes,
        }


@dataclass
class TrainConfig:
    """Everything a run needs to be rebuilt or resumed; the resolved preset included."""

    env_id: str  # gymnasium id, e.g. CartPole-v1, HalfCheetah-v5, ALE/Pong-v5
    algo: str  # key of trainer.learners.registry.LEARNERS; "mixed" for B2 (the members' are in member_configs)
    timesteps: int  # T, env steps of the whole run (all cycles)
    cycles: int = 5  # M, cycles = snapshots
    alpha0: float | None = None  # alpha_0 of Eq. 1; None: the preset's rate
    lr_schedule: str = "constant"  # the preset's own schedule of alpha0 (plain/B1): constant|linear
    members: int = 3  # m, members the selection keeps
    seed: int = 0  # seeds learner, envs, reservoir; B1 derives member seeds (trainer.seeds)
    n_envs: int | None = None  # parallel envs (DummyVecEnv); None: the preset's
    baseline: str = SEERL  # a name of trainer.training.baselines.BASELINES ("none": SEERL itself)
    selector: str = "eval-return"  # selection run at the end (trainer.selection.objective)
    # greedy episodes per snapshot (its measured return), per candidate of the decision, and
    # of the decision's confirmation; None: the env family's (trainer.snapshots.measure), 0: none
    eval_episodes: int | None = None
    decide_episodes: int | None = None
    confirm_episodes: int | None = None
    rank_by: str = "mean"  # the decision's ranking: mean | cvar10 (seerl.tail)
    epsilon: float = 0.01  # Eq. 4's match radius on actions rescaled to [-1, 1] (selection)
    env: dict = field(default_factory=dict)  # env spec (seerl.envspec) the manifest records
    family: str = "classic"  # preset family: classic | mujoco | atari
    policy: str = "MlpPolicy"  # SB3 policy alias (CnnPolicy for images)
    hyperparameters: dict = field(default_factory=dict)  # SB3 constructor kwargs (JSON form)
    normalize: bool = False  # VecNormalize observations (statistics saved per snapshot)
    normalize_reward: bool = False  # VecNormalize rewards too (training only)
    clip_reward: bool = False  # sign-clip rewards in training (Atari), never in the manifest
    action_noise_sigma: float | None = (
        None  # TD3/DDPG Gaussian exploration noise (fraction of range)
    )
    action_noise_type: str = "normal"  # TD3/DDPG noise process: normal | ornstein-uhlenbeck
    reservoir_size: int = 10_000  # K, transitions sampled uniformly over the run
    perturb_scale: float = 0.1  # B3: noise std added to each tensor, as a fraction of its std
    perturb_updates: int = 10  # cyclic-gradient-noise: updates per cycle start with random grads
    logs_per_cycle: int = 10  # progress.csv rows per cycle (at least)
    tensorboard: bool = False  # also write TensorBoard logs to RUN_DIR/tb
    progress_bar: bool = True  # tqdm bar with cycle, lr and recent return
    seerl_version: str = __version__  # the SEERL that wrote the run
    algos: str | None = None  # B2: the member mix, e.g. "a2c:2,acer:2,acktr:1"
    member_configs: list[dict] = field(default_factory=list)  # B2: each member's config, in order
    # the resolved settings, {key: {"value", "source"}} as `seerl presets` prints them
    resolved_settings: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> TrainConfig:
        data = with_alpha0(data)  # run directories written before alpha_0 had one name
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown config keys {unknown}; known: {sorted(known)}")
        return cls(**data)

    def save(self, run_dir: Path) -> None:
        write_json_atomic(Path(run_dir) / CONFIG_FILE, self.to_json(), allow_nan=True)


def coerce_value(text: str) -> Any:
    """A ``--set key=value`` value: JSON when it parses (numbers, bools, lists), else the string."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        low = text.lower()
        if low in ("true", "false"):
            return low == "true"
        if low in ("none", "null"):
            return None
        return text
