"""Per-learner total error L'_i(s), action distribution and deterministic action
(docs/selection.md, Eq. 5-7 of the paper): the formulas of SB3's learners.

``trainer.learners.error_terms.evaluate_snapshot`` runs one SB3 snapshot over the K logged transitions with its *own* networks
(batched, ``torch.no_grad``) and returns a :class:`~trainer.types.SnapshotEvaluation`. Each
learner's formula is its record's ``error_terms`` (``trainer.learners.record``): SB3's learners' are here; a
learner written in this project (Rainbow, ACER) has its own in ``trainer.learners.algos.evaluate``.
Every policy learner's L' is Eq. 7, L' = pi_loss + C_v * V_loss with pi_loss = -log pi(a|s) A(s, a)
(Eq. 6) at the logged action; the actor-critics (SAC, TD3, DDPG) take A from their own critics,
never their training actor loss (whose size is |Q|). Both terms are returned next to L'.
Notation: delta = r + gamma (1 - done) V(s') - V(s); a terminal s' (``done``; a truncation is not
terminal) has no bootstrap, as in SB3's own targets.

Deterministic actions are in env units and equal ``model.predict(obs, deterministic=True)`` on the
observations normalised with the snapshot's own statistics. Distributions are in the scale SB3
uses internally (the [-1, 1] squashed scale for SAC/TD3/DDPG, env units for A2C/PPO/TRPO).
Rewards are the logged ones, rescaled as VecNormalize did when the run normalised rewards (so the
TD errors are on the critics' own scale).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.distributions import (
    CategoricalDistribution,
    SquashedDiagGaussianDistribution,
)

from trainer.learners.record import exploration_sigma
from trainer.types import ActionDistribution, SnapshotEvaluation, Transitions

SAC_VALUE_SAMPLES = 8  # sampled a' ~ pi(s) per state for SAC's soft value V(s) (and V(s'))
ACTOR_CRITIC_C_V = 1.0  # C_v of Eq. 7 for SAC/TD3/DDPG: their critic has its own optimiser
DEFAULT_CHUNK = 2_048  # transitions per forward pass: bounds memory for CNN snapshots


class TransitionBatch:
    """One slice of the transitions as tensors on the model's device (observations normalised).

    ``obs``, ``next_obs``: as ``policy.obs_to_tensor`` makes them; ``actions_np``: the logged
    actions (env units); ``rewards``, ``not_done`` = 1 - done: (K,) float32 tensors.
    """

    def __init__(self, model: BaseAlgorithm, tr: Transitions, sl: slice, norm: Mapping | None):
        policy = model.policy
        self.obs = policy.obs_to_tensor(normalize_observations(tr.obs[sl], norm))[0]
        self.next_obs = policy.obs_to_tensor(normalize_observations(tr.next_obs[sl], norm))[0]
        device = policy.device
        self.actions_np = np.asarray(tr.actions[sl])
        rewards = normalize_rewards(tr.rewards[sl], norm)
        self.rewards = torch.as_tensor(rewards, device=device)
        self.not_done = 1.0 - torch.as_tensor(np.asarray(tr.dones[sl], np.float32), device=device)
        self.device = device


def normalize_observations(obs: np.ndarray, normalization: Mapping[str, Any] | None) -> np.ndarray:
    """VecNormalize's transform: clip((obs - mean) / sqrt(var + epsilon), -clip_obs, clip_obs)."""
    if normalization is None:
        return np.asarray(obs)
    mean = np.asarray(normalization["mean"], dtype=np.float64)
    var = np.asarray(normalization["var"], dtype=np.float64)
    eps = float(normalization.get("epsilon", 1e-8))
    clip = float(normalization.get("clip_obs", 10.0))
    scaled = (np.asarray(obs, dtype=np.float64) - mean) / np.sqrt(var + eps)
    return np.clip(scaled, -clip, clip).astype(np.float32)


def normalize_rewards(rewards: np.ndarray, normalization: Mapping[str, Any] | None) -> np.ndarray:
    """Rewards on the critics' scale: VecNormalize's r / sqrt(ret_var + eps), clipped to +-10,
    when the run normalised rewards (``ret_var`` in the statistics); else the logged rewards."""
    rewards = np.asarray(rewards, dtype=np.float64)
    if normalization is not None and "ret_var" in normalization:
        eps = float(normalization.get("epsilon", 1e-8))
        clip = float(normalization.get("clip_reward", 10.0))
        rewards = np.clip(rewards / np.sqrt(float(normalization["ret_var"]) + eps), -clip, clip)
    return rewards.astype(np.float32)


def _env_actions(model: BaseAlgorithm, actions: torch.Tensor) -> np.ndarray:
    """The post-processing of ``BasePolicy.predict``: reshape, then unscale or clip a Box action."""
    policy = model.policy
    out = actions.cpu().numpy().reshape((-1, *policy.action_space.shape))
    if isinstance(policy.action_space, spaces.Box):
        if policy.squash_output:
            out = policy.unscale_action(out)
        else:
            out = np.clip(out, policy.action_space.low, policy.action_space.high)
    return out


def _scaled_logged_actions(model: BaseAlgorithm, chunk: TransitionBatch) -> torch.Tensor:
    """Logged env-unit actions in the [-1, 1] scale the off-policy critics were trained on."""
    scaled = model.policy.scale_action(chunk.actions_np.astype(np.float32))
    return torch.as_tensor(np.clip(scaled, -1.0, 1.0), device=chunk.device)


def _min_q(q_values: tuple[torch.Tensor, ...]) -> torch.Tensor:
    return torch.cat(q_values, dim=1).min(dim=1).values  # min over the critics, (K,)


# --------------------------------------------------------------------------- learners


def _distribution_and_values(policy: Any, obs: torch.Tensor) -> tuple[Any, torch.Tensor]:
    """pi(.|s) and V(s) from one features pass, as ActorCriticPolicy.evaluate_actions does it
    (a CNN policy would otherwise run its features extractor twice)."""
    features = policy.extract_features(obs)
    if policy.share_features_extractor:
        latent_pi, latent_vf = policy.mlp_extractor(features)
    else:
        latent_pi = policy.mlp_extractor.forward_actor(features[0])
        latent_vf = policy.mlp_extractor.forward_critic(features[1])
    return policy._get_action_dist_from_latent(latent_pi), policy.value_net(latent_vf).flatten()


def on_policy_terms(
    model: BaseAlgorithm, chunk: TransitionBatch, gamma: float, seed: int
) -> SnapshotEvaluation:
    """A2C / PPO / TRPO, Eq. 5–7.

    V_loss(s) = delta = r + gamma (1 - done) V(s') - V(s)           (Eq. 5, the TD error itself)
    pi_loss   = -log pi(a|s) * A(s, a),  A = delta (one-step)       (Eq. 6)
    L'(s, a)  = pi_loss + C_v * V_loss                               (Eq. 7)
    V_loss is the TD error itself, not its square (docs/selection.md). C_v is the learner's
    vf_coef (A2C, PPO). TRPO fits its value function with its own optimiser at full weight (SB3
    stores vf_coef = 0 only because no loss is shared), so C_v = 1 for TRPO.
    """
    policy = model.policy
    dist, values = _distribution_and_values(policy, chunk.obs)
    next_values = policy.predict_values(chunk.next_obs).flatten()
    if isinstance(policy.action_space, spaces.Discrete):
        logged = torch.as_tensor(chunk.actions_np.astype(np.int64), device=chunk.device)
    else:
        logged = torch.as_tensor(chunk.actions_np.astype(np.float32), device=chunk.device)
    log_prob = dist.log_prob(logged)
    delta = chunk.rewards + gamma * chunk.not_done * next_values - values  # Eq. 5
    c_v = 1.0 if type(model).__name__ == "TRPO" else float(model.vf_coef)
    pi_loss = -log_prob * delta  # Eq. 6
    errors = pi_loss + c_v * delta  # Eq. 7
    if isinstance(dist, CategoricalDistribution):
        distribution = ActionDistribution(
            "categorical", logits=dist.distribution.logits.cpu().numpy()
        )
    elif isinstance(getattr(dist, "distribution", None), torch.distributions.Normal):
        normal = dist.distribution
        distribution = ActionDistribution(
            "gaussian", mean=normal.mean.cpu().numpy(), log_std=normal.stddev.log().cpu().numpy()
        )
    else:
        raise ValueError(
            f"selection supports Discrete and Box action spaces; got {type(dist).__name__}"
        )
    actions = _env_actions(model, dist.get_actions(deterministic=True))
    return SnapshotEvaluation(
        actions, distribution, errors.cpu().numpy(), pi_loss.cpu().numpy(), delta.cpu().numpy()
    )


def _q_learner(
    q_values: torch.Tensor, next_q_target: torch.Tensor, chunk: TransitionBatch, gamma: float
):
    """DQN / QR-DQN: delta = r + gamma (1 - done) max_a' Q_target(s', a') - Q(s, a)."""
    logged = torch.as_tensor(chunk.actions_np.astype(np.int64), device=chunk.device).reshape(-1, 1)
    q_sa = q_values.gather(1, logged).flatten()
    target = chunk.rewards + gamma * chunk.not_done * next_q_target.max(dim=1).values
    return (target - q_sa).cpu().numpy()


def dqn_terms(
    model: BaseAlgorithm, chunk: TransitionBatch, gamma: float, seed: int
) -> SnapshotEvaluation:
    """DQN: TD error with the snapshot's q_net and q_net_target; distribution softmax(Q)."""
    q_values = model.policy.q_net(chunk.obs)  # (K, n)
    errors = _q_learner(q_values, model.policy.q_net_target(chunk.next_obs), chunk, gamma)
    actions = q_values.argmax(dim=1).cpu().numpy()
    logits = ActionDistribution("categorical", logits=q_values.cpu().numpy())
    return SnapshotEvaluation(actions, logits, errors, v_loss=errors)


def qrdqn_terms(
    model: BaseAlgorithm, chunk: TransitionBatch, gamma: float, seed: int
) -> SnapshotEvaluation:
    """QR-DQN: the DQN TD error on the quantile means Q = mean_j theta_j (target likewise)."""
    q_values = model.policy.quantile_net(chunk.obs).mean(dim=1)  # (K, n_quantiles, n) -> (K, n)
    next_q = model.policy.quantile_net_target(chunk.next_obs).mean(dim=1)
    errors = _q_learner(q_values, next_q, chunk, gamma)
    actions = q_values.argmax(dim=1).cpu().numpy()
    logits = ActionDistribution("categorical", logits=q_values.cpu().numpy())
    return SnapshotEvaluation(actions, logits, errors, v_loss=errors)


def sac_standard_normals(
    seed: int, n_samples: int, n_states: int, action_dim: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """The standard normal draws of SAC's sampled actions: (eps_s, eps_next), each
    (n_samples, n_states, action_dim), from a CPU generator seeded with ``seed`` (reproducible,
    and independent of torch's global generator)."""
    generator = torch.Generator(device="cpu").manual_seed(int(seed))
    shape = (n_samples, n_states, action_dim)
    return torch.randn(shape, generator=generator), torch.randn(shape, generator=generator)


def _squashed_log_prob(
    mean: torch.Tensor, log_std: torch.Tensor, actions: torch.Tensor, pre_tanh: torch.Tensor | None
) -> torch.Tensor:
    """log pi(a|s) of SB3's tanh-squashed diagonal Gaussian, (...,) for actions (..., K, d).

    SB3's own ``SquashedDiagGaussianDistribution.log_prob``: log N(u; mean, std) summed over d,
    minus sum_d log(1 - a_d^2 + 1e-6), with u = atanh(a) (clamped) when ``pre_tanh`` is None.
    """
    lead = actions.shape[:-2]
    n = int(np.prod(lead)) if lead else 1
    d = mean.shape[-1]
    dist = SquashedDiagGaussianDistribution(d).proba_distribution(
        mean.repeat(n, 1), log_std.repeat(n, 1)
    )  # rows: sample-major copies of the K states
    flat_u = None if pre_tanh is None else pre_tanh.reshape(-1, d)
    return dist.log_prob(actions.reshape(-1, d), flat_u).reshape(*lead, -1)


def _sac_soft_value(
    critic: Any,
    obs: torch.Tensor,
    mean: torch.Tensor,
    log_std: torch.Tensor,
    eps: torch.Tensor,
    alpha: torch.Tensor,
) -> torch.Tensor:
    """V(s) = 1/n sum_n [min_j Q_j(s, a_n) - alpha log pi(a_n|s)],  a_n = tanh(mean + std eps_n).

    ``eps`` (n, K, d); returns (K,). ``critic`` is the online critic for V(s), the target critic
    for the bootstrap V(s').
    """
    n_samples, n_states, d = eps.shape
    pre_tanh = mean.unsqueeze(0) + log_std.exp().unsqueeze(0) * eps.to(mean.device)  # (n, K, d)
    actions = torch.tanh(pre_tanh)
    log_prob = _squashed_log_prob(mean, log_std, actions, pre_tanh)  # (n, K)
    repeated = obs.repeat(n_samples, *([1] * (obs.dim() - 1)))  # (n K, *obs_shape)
    q = _min_q(critic(repeated, actions.reshape(n_samples * n_states, d)))
    return (q.reshape(n_samples, n_states) - alpha * log_prob).mean(dim=0)


def sac_terms(
    model: BaseAlgorithm, chunk: TransitionBatch, gamma: float, seed: int
) -> SnapshotEvaluation:
    """SAC, Eq. 5-7 with the advantage from SAC's own critics, in the [-1, 1] action scale.

    a        = the logged action (scaled to [-1, 1]); Q = min_j Q_j (SAC's twin-critic minimum)
    V(s)     = E_{a'~pi(s)}[Q(s, a') - alpha log pi(a'|s)]     (SAC's soft value, n sampled a')
    A(s, a)  = Q(s, a) - V(s)
    pi_loss  = -log pi(a|s) * A(s, a)                           (Eq. 6; log pi of the squashed
                                                                 Gaussian at the logged action)
    V_loss   = y - mean_j Q_j(s, a),  y = r + gamma (1 - done) V_target(s')
               V_target(s') = E_{a''~pi(s')}[min_j Q_target_j(s', a'') - alpha log pi(a''|s')]
               (the critics' TD error: SB3 regresses every Q_j to y; the expectation over
               n sampled a'' is the mean of SB3's one-sample target)
    L'       = pi_loss + C_v * V_loss,  C_v = 1 (the critic has its own optimiser, full weight)
    n = ``SAC_VALUE_SAMPLES``; the draws come from ``sac_standard_normals(seed)`` so selection is
    reproducible. The distribution is the pre-tanh Gaussian (mean, log_std): KL is invariant under
    the tanh squash. Not SAC's training actor loss alpha log pi - Q: its size is |Q|.
    """
    policy = model.policy
    if getattr(policy, "use_sde", False):
        raise ValueError("selection does not support SAC with gSDE (use_sde=True)")
    log_ent = getattr(model, "log_ent_coef", None)
    alpha = torch.exp(log_ent.detach()) if log_ent is not None else model.ent_coef_tensor
    mean, log_std, _ = policy.actor.get_action_dist_params(chunk.obs)  # (K, d) pre-tanh
    next_mean, next_log_std, _ = policy.actor.get_action_dist_params(chunk.next_obs)
    eps_s, eps_next = sac_standard_normals(seed, SAC_VALUE_SAMPLES, *mean.shape)
    value = _sac_soft_value(policy.critic, chunk.obs, mean, log_std, eps_s, alpha)
    next_value = _sac_soft_value(
        policy.critic_target, chunk.next_obs, next_mean, next_log_std, eps_next, alpha
    )
    target = chunk.rewards + gamma * chunk.not_done * next_value
    logged = _scaled_logged_actions(model, chunk)
    q_logged = torch.cat(policy.critic(chunk.obs, logged), dim=1)  # (K, n_critics)
    v_loss = target - q_logged.mean(dim=1)
    advantage = q_logged.min(dim=1).values - value
    pi_loss = -_squashed_log_prob(mean, log_std, logged, None) * advantage  # Eq. 6
    errors = pi_loss + ACTOR_CRITIC_C_V * v_loss  # Eq. 7
    actions = _env_actions(model, torch.tanh(mean))  # SB3's deterministic SAC action
    distribution = ActionDistribution(
        "gaussian", mean=mean.cpu().numpy(), log_std=log_std.cpu().numpy()
    )
    return SnapshotEvaluation(
        actions, distribution, errors.cpu().numpy(), pi_loss.cpu().numpy(), v_loss.cpu().numpy()
    )


def td3_terms(
    model: BaseAlgorithm, chunk: TransitionBatch, gamma: float, seed: int
) -> SnapshotEvaluation:
    """TD3 / DDPG (SB3's DDPG is TD3 with one critic), Eq. 5-7 with the critics' advantage.

    a        = the logged action (scaled to [-1, 1]); mu(s) the deterministic actor
    pi(.|s)  = N(mu(s), sigma^2 I), sigma = ``trainer.learners.record.exploration_sigma`` (the Gaussian
               exploration noise, the same one the KL and the bundle use)
    A(s, a)  = Q_1(s, a) - Q_1(s, mu(s))      (Q_1: the critic TD3's actor is trained on)
    pi_loss  = -log pi(a|s) * A(s, a)          (Eq. 6)
    V_loss   = y - mean_j Q_j(s, a),  y = r + gamma (1 - done) min_j Q_target_j(s', mu_target(s'))
               (the critics' TD error, SB3's target without TD3's smoothing noise: its mean is
               zero, and selection is deterministic)
    L'       = pi_loss + C_v * V_loss,  C_v = 1 (the critic has its own optimiser, full weight)
    Not the training actor loss -Q_1(s, mu(s)): its size is |Q|.
    """
    policy = model.policy
    mu = policy.actor(chunk.obs)  # (K, d) in [-1, 1]
    next_q = _min_q(policy.critic_target(chunk.next_obs, policy.actor_target(chunk.next_obs)))
    target = chunk.rewards + gamma * chunk.not_done * next_q
    logged = _scaled_logged_actions(model, chunk)
    q_logged = torch.cat(policy.critic(chunk.obs, logged), dim=1)  # (K, n_critics)
    v_loss = target - q_logged.mean(dim=1)
    advantage = q_logged[:, 0] - policy.critic.q1_forward(chunk.obs, mu).flatten()
    sigma = exploration_sigma(model)
    log_prob = torch.distributions.Normal(mu, sigma).log_prob(logged).sum(dim=1)
    pi_loss = -log_prob * advantage  # Eq. 6
    errors = pi_loss + ACTOR_CRITIC_C_V * v_loss  # Eq. 7
    mean = mu.cpu().numpy()
    log_std = np.full(mean.shape, np.log(sigma))
    distribution = ActionDistribution("gaussian", mean=mean, log_std=log_std)
    actions = _env_actions(model, mu)
    return SnapshotEvaluation(
        actions, distribution, errors.cpu().numpy(), pi_loss.cpu().numpy(), v_loss.cpu().numpy()
    )
