"""Per-learner total error L'_i(s), action distribution and deterministic action (DESIGN §4).

``evaluate_snapshot`` runs one SB3 snapshot over the K logged transitions with its *own* networks
(batched, ``torch.no_grad``) and returns a :class:`~trainer.types.SnapshotEvaluation`. Each
learner's formula sits next to its code: SB3's learners here (``EVALUATORS``); a learner written in
this project (Rainbow, ACER, ACKTR) implements ``selection_terms(batch, gamma, seed)`` itself. Notation: delta = r + gamma (1 - done) V(s') - V(s); a
terminal s' (``done``; a truncation is not terminal) has no bootstrap, as in SB3's own targets.

Deterministic actions are in env units and equal ``model.predict(obs, deterministic=True)`` on the
observations normalised with the snapshot's own statistics. Distributions are in the scale SB3
uses internally (the [-1, 1] squashed scale for SAC/TD3/DDPG, env units for A2C/PPO/TRPO).
Rewards are the logged ones, rescaled as VecNormalize did when the run normalised rewards (so the
TD errors are on the critics' own scale).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.distributions import CategoricalDistribution

from trainer.types import ActionDistribution, SnapshotEvaluation, Transitions

DEFAULT_EXPLORATION_SIGMA = 0.1  # TD3/DDPG without an action_noise object (scaled action units)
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


def _on_policy(
    model: BaseAlgorithm, chunk: TransitionBatch, gamma: float, seed: int
) -> SnapshotEvaluation:
    """A2C / PPO / TRPO, Eq. 5–7.

    V_loss(s) = delta = r + gamma (1 - done) V(s') - V(s)           (Eq. 5, the TD error itself)
    pi_loss   = -log pi(a|s) * A(s, a),  A = delta (one-step)       (Eq. 6)
    L'(s, a)  = pi_loss + C_v * V_loss                               (Eq. 7)
    DESIGN writes V_loss as the TD error, not its square; we follow it. C_v is the learner's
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
    errors = -log_prob * delta + c_v * delta  # Eq. 6 + Eq. 7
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
    return SnapshotEvaluation(actions, distribution, errors.cpu().numpy())


def _q_learner(
    q_values: torch.Tensor, next_q_target: torch.Tensor, chunk: TransitionBatch, gamma: float
):
    """DQN / QR-DQN: delta = r + gamma (1 - done) max_a' Q_target(s', a') - Q(s, a)."""
    logged = torch.as_tensor(chunk.actions_np.astype(np.int64), device=chunk.device).reshape(-1, 1)
    q_sa = q_values.gather(1, logged).flatten()
    target = chunk.rewards + gamma * chunk.not_done * next_q_target.max(dim=1).values
    return (target - q_sa).cpu().numpy()


def _dqn(
    model: BaseAlgorithm, chunk: TransitionBatch, gamma: float, seed: int
) -> SnapshotEvaluation:
    """DQN: TD error with the snapshot's q_net and q_net_target; distribution softmax(Q)."""
    q_values = model.policy.q_net(chunk.obs)  # (K, n)
    errors = _q_learner(q_values, model.policy.q_net_target(chunk.next_obs), chunk, gamma)
    actions = q_values.argmax(dim=1).cpu().numpy()
    return SnapshotEvaluation(
        actions, ActionDistribution("categorical", logits=q_values.cpu().numpy()), errors
    )


def _qrdqn(
    model: BaseAlgorithm, chunk: TransitionBatch, gamma: float, seed: int
) -> SnapshotEvaluation:
    """QR-DQN: the DQN TD error on the quantile means Q = mean_j theta_j (target likewise)."""
    q_values = model.policy.quantile_net(chunk.obs).mean(dim=1)  # (K, n_quantiles, n) -> (K, n)
    next_q = model.policy.quantile_net_target(chunk.next_obs).mean(dim=1)
    errors = _q_learner(q_values, next_q, chunk, gamma)
    actions = q_values.argmax(dim=1).cpu().numpy()
    return SnapshotEvaluation(
        actions, ActionDistribution("categorical", logits=q_values.cpu().numpy()), errors
    )


def _sac(
    model: BaseAlgorithm, chunk: TransitionBatch, gamma: float, seed: int
) -> SnapshotEvaluation:
    """SAC: critic TD error plus actor loss, in the [-1, 1] action scale.

    y        = r + gamma (1 - done) [min_j Q_target_j(s', a') - alpha log pi(a'|s')],  a' ~ pi(s')
    critic   = y - mean_j Q_j(s, a)          (the mean of the twin critics' TD errors)
    actor    = alpha log pi(ã|s) - min_j Q_j(s, ã),  ã ~ pi(s)
    L'       = critic + actor
    a' and ã are drawn from a generator seeded with ``seed`` so selection is reproducible. The
    distribution is the pre-tanh Gaussian (mean, log_std): KL is invariant under the tanh squash.
    """
    policy = model.policy
    if getattr(policy, "use_sde", False):
        raise ValueError("selection does not support SAC with gSDE (use_sde=True)")
    log_ent = getattr(model, "log_ent_coef", None)
    alpha = torch.exp(log_ent) if log_ent is not None else model.ent_coef_tensor
    mean, log_std, _ = policy.actor.get_action_dist_params(chunk.obs)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        next_actions, next_log_prob = policy.actor.action_log_prob(chunk.next_obs)
        pi_actions, log_prob = policy.actor.action_log_prob(chunk.obs)
    next_v = _min_q(policy.critic_target(chunk.next_obs, next_actions)) - alpha * next_log_prob
    target = chunk.rewards + gamma * chunk.not_done * next_v
    q_logged = torch.cat(policy.critic(chunk.obs, _scaled_logged_actions(model, chunk)), dim=1)
    critic_td = target - q_logged.mean(dim=1)
    actor_loss = alpha * log_prob - _min_q(policy.critic(chunk.obs, pi_actions))
    actions = _env_actions(model, torch.tanh(mean))  # SB3's deterministic SAC action
    distribution = ActionDistribution(
        "gaussian", mean=mean.cpu().numpy(), log_std=log_std.cpu().numpy()
    )
    return SnapshotEvaluation(actions, distribution, (critic_td + actor_loss).cpu().numpy())


def exploration_sigma(model: BaseAlgorithm, action_dim: int) -> np.ndarray:
    """The Gaussian exploration sigma of TD3/DDPG (scaled units): action_noise's, else 0.1."""
    noise = getattr(model, "action_noise", None)
    noise = getattr(noise, "noises", [noise])[0] if noise is not None else None  # vectorised
    sigma = getattr(noise, "_sigma", None)
    if sigma is None:
        return np.full(action_dim, DEFAULT_EXPLORATION_SIGMA)
    return np.broadcast_to(np.asarray(sigma, dtype=np.float64).reshape(-1), (action_dim,)).copy()


def _td3(
    model: BaseAlgorithm, chunk: TransitionBatch, gamma: float, seed: int
) -> SnapshotEvaluation:
    """TD3 / DDPG (SB3's DDPG is TD3 with one critic): critic TD error plus actor loss.

    y        = r + gamma (1 - done) min_j Q_target_j(s', mu_target(s'))
               (without TD3's target smoothing noise: its mean is zero, and selection is
               deterministic)
    critic   = y - mean_j Q_j(s, a)
    actor    = -Q_1(s, mu(s))
    L'       = critic + actor
    Distribution: Gaussian N(mu(s), sigma) with the exploration sigma, in the [-1, 1] scale.
    """
    policy = model.policy
    mu = policy.actor(chunk.obs)  # (K, d) in [-1, 1]
    next_q = _min_q(policy.critic_target(chunk.next_obs, policy.actor_target(chunk.next_obs)))
    target = chunk.rewards + gamma * chunk.not_done * next_q
    q_logged = torch.cat(policy.critic(chunk.obs, _scaled_logged_actions(model, chunk)), dim=1)
    critic_td = target - q_logged.mean(dim=1)
    actor_loss = -policy.critic.q1_forward(chunk.obs, mu).flatten()
    mean = mu.cpu().numpy()
    log_std = np.broadcast_to(np.log(exploration_sigma(model, mean.shape[1])), mean.shape)
    distribution = ActionDistribution("gaussian", mean=mean, log_std=log_std.copy())
    actions = _env_actions(model, mu)
    return SnapshotEvaluation(actions, distribution, (critic_td + actor_loss).cpu().numpy())


def _own_formula(
    model: BaseAlgorithm, batch: TransitionBatch, gamma: float, seed: int
) -> SnapshotEvaluation:
    """A learner written here (Rainbow, ACER, ACKTR) states its formula next to its own code."""
    return model.selection_terms(batch, gamma, seed)


Evaluator = Callable[[BaseAlgorithm, TransitionBatch, float, int], SnapshotEvaluation]

EVALUATORS: dict[str, Evaluator] = {
    "a2c": _on_policy,
    "ppo": _on_policy,
    "trpo": _on_policy,
    "dqn": _dqn,
    "qrdqn": _qrdqn,
    "sac": _sac,
    "td3": _td3,
    "ddpg": _td3,
}


def _concat(parts: list[SnapshotEvaluation]) -> SnapshotEvaluation:
    def cat(values: list[np.ndarray | None]) -> np.ndarray | None:
        return None if values[0] is None else np.concatenate(values)

    dists = [p.distribution for p in parts]
    distribution = ActionDistribution(
        dists[0].kind,
        logits=cat([d.logits for d in dists]),
        mean=cat([d.mean for d in dists]),
        log_std=cat([d.log_std for d in dists]),
    )
    return SnapshotEvaluation(
        np.concatenate([p.actions for p in parts]),
        distribution,
        np.concatenate([p.errors for p in parts]).astype(np.float64),
    )


def evaluate_snapshot(
    model: BaseAlgorithm,
    algo: str,
    transitions: Transitions,
    normalization: Mapping[str, Any] | None = None,
    *,
    gamma: float | None = None,
    chunk_size: int = DEFAULT_CHUNK,
    seed: int = 0,
) -> SnapshotEvaluation:
    """Actions a_i(s), distribution pi_i(s) and total error L'_i(s) of one snapshot on K states.

    Args:
        model: the snapshot's SB3 model (its own networks are used throughout).
        algo: a key of EVALUATORS (the trainer's algorithm name); a learner outside it provides
            ``model.selection_terms(batch: TransitionBatch, gamma, seed) -> SnapshotEvaluation``.
        transitions: the run's K logged transitions, raw observations.
        normalization: the snapshot's VecNormalize statistics {"mean", "var", "clip_obs",
            "epsilon"}, or None when training did not normalise observations.
        gamma: discount; default the model's own.
        chunk_size: transitions per batched forward pass.
        seed: seeds SAC's sampled actions (chunk c uses seed + c).
    """
    evaluator = EVALUATORS.get(algo)
    if evaluator is None and callable(getattr(model, "selection_terms", None)):
        evaluator = _own_formula
    if evaluator is None:
        raise ValueError(
            f"selection has no error formula for {algo!r}; known: {sorted(EVALUATORS)}, or a "
            "learner class with a selection_terms(batch, gamma, seed) method"
        )
    n_states = len(transitions.rewards)
    if n_states == 0:
        raise ValueError("the run has no sampled transitions to evaluate snapshots on")
    discount = float(model.gamma if gamma is None else gamma)
    model.policy.set_training_mode(False)
    parts = []
    with torch.no_grad():
        for c, start in enumerate(range(0, n_states, chunk_size)):
            chunk = TransitionBatch(
                model, transitions, slice(start, start + chunk_size), normalization
            )
            parts.append(evaluator(model, chunk, discount, seed + c))
    return _concat(parts)
