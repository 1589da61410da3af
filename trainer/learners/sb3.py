"""The records (``trainer.learners.record.Learner``) of Stable-Baselines3's and sb3-contrib's learners.

Each names its exporter (``trainer.selection.bundle``) and its selection formula (``trainer.learners.error_terms``).
Their presets come from RL Zoo (``trainer.presets.zoo``) with the project's fallback per env family
(``trainer.presets.family``), so the records hold none.
"""

from __future__ import annotations

from sb3_contrib import QRDQN, TRPO
from stable_baselines3 import A2C, DDPG, DQN, PPO, SAC, TD3

from trainer.learners import error_formulas as terms
from trainer.learners import exporters as export
from trainer.learners.record import Learner

_BOTH = ("discrete", "box")
_ACTOR_CRITIC_HEADS = ("categorical", "gaussian")

# on-policy: rollouts
A2C_LEARNER = Learner(
    name="a2c",
    cls=A2C,
    actions=_BOTH,
    on_policy=True,
    alpha0=7e-4,
    heads=_ACTOR_CRITIC_HEADS,
    exporter=export.export_actor_critic,
    error_terms=terms.on_policy_terms,
)
PPO_LEARNER = Learner(
    name="ppo",
    cls=PPO,
    actions=_BOTH,
    on_policy=True,
    alpha0=3e-4,
    heads=_ACTOR_CRITIC_HEADS,
    exporter=export.export_actor_critic,
    error_terms=terms.on_policy_terms,
    zip_markers=("n_epochs", "clip_range"),
)
TRPO_LEARNER = Learner(
    name="trpo",
    cls=TRPO,
    actions=_BOTH,
    on_policy=True,
    alpha0=1e-3,
    heads=_ACTOR_CRITIC_HEADS,
    exporter=export.export_actor_critic,
    error_terms=terms.on_policy_terms,
    cycles_trust_region=True,
    zip_markers=("cg_max_steps", "line_search_shrinking_factor"),
)

# off-policy: a replay buffer
SAC_LEARNER = Learner(
    name="sac",
    cls=SAC,
    actions=("box",),
    on_policy=False,
    alpha0=3e-4,
    heads=("squashed_gaussian",),
    exporter=export.export_sac,
    error_terms=terms.sac_terms,
)
TD3_LEARNER = Learner(
    name="td3",
    cls=TD3,
    actions=("box",),
    on_policy=False,
    alpha0=1e-3,
    heads=("deterministic",),
    exporter=export.export_td3,
    error_terms=terms.td3_terms,
)
# DDPG saves what TD3 saves; its constructor fixes these three (SB3's ddpg.py)
DDPG_LEARNER = Learner(
    name="ddpg",
    cls=DDPG,
    actions=("box",),
    on_policy=False,
    alpha0=1e-3,
    heads=("deterministic",),
    exporter=export.export_td3,
    error_terms=terms.td3_terms,
    zip_markers=("policy_delay=1", "target_noise_clip=0.0", "policy_kwargs.n_critics=1"),
)
DQN_LEARNER = Learner(
    name="dqn",
    cls=DQN,
    actions=("discrete",),
    on_policy=False,
    alpha0=1e-4,
    heads=("qvalues",),
    exporter=export.export_dqn,
    error_terms=terms.dqn_terms,
)
QRDQN_LEARNER = Learner(
    name="qrdqn",
    cls=QRDQN,
    actions=("discrete",),
    on_policy=False,
    alpha0=5e-5,
    heads=("qvalues",),
    exporter=export.export_qrdqn,
    error_terms=terms.qrdqn_terms,
)

SB3_LEARNERS = (
    A2C_LEARNER, PPO_LEARNER, TRPO_LEARNER,
    SAC_LEARNER, TD3_LEARNER, DDPG_LEARNER, DQN_LEARNER, QRDQN_LEARNER,
)  # fmt: skip
