"""ACKTR (Wu et al. 2017, "Scalable trust-region method for deep reinforcement learning using
Kronecker-factored approximation"): SB3's A2C with the K-FAC natural-gradient optimiser and its
trust-region step size (:mod:`trainer.learners.algos.kfac`), over every linear and conv layer (the Nature
CNN's convs use the KFC factors of Grosse & Martens 2016, as in Wu et al. 2017 on Atari).

The loss is A2C's (policy gradient, value MSE, entropy). Before the loss backward pass, a Fisher
backward pass updates the Kronecker factors: the negative log-likelihood of the rollout's actions
(samples of the current policy: no update happened since they were drawn) plus, for the critic,
that of a Gaussian N(V(s), 1) at a sample V(s) + eps (Wu et al. 2017, Sec. 3.1: the critic is
fitted as a Gaussian model). ``learning_rate`` (Eq. 1's schedule) is K-FAC's eta_max, and with
``scale_trust_region`` it also scales the KL bound, so the cyclic rate scales the K-FAC step.
No gradient clipping: the trust region bounds the step. Exported and evaluated exactly like A2C
(its policy is SB3's ``ActorCriticPolicy``).
"""

from __future__ import annotations

from typing import Any

import torch
from gymnasium import spaces
from stable_baselines3 import A2C
from stable_baselines3.common.utils import explained_variance
from torch.nn import functional as F

from trainer.learners.algos.kfac import KFACOptimizer


class ACKTR(A2C):
    """A2C + K-FAC. Defaults: Wu et al. 2017 / OpenAI Baselines (lr 0.25, kl_clip 0.001,
    n_steps 20, momentum 0.9, stat_decay 0.99, damping 0.01, inverse every 10 updates)."""

    def __init__(
        self,
        policy: Any,
        env: Any,
        learning_rate: Any = 0.25,
        n_steps: int = 20,
        gamma: float = 0.99,
        gae_lambda: float = 1.0,
        ent_coef: float = 0.01,
        vf_coef: float = 0.5,
        vf_fisher_coef: float = 1.0,
        momentum: float = 0.9,
        stat_decay: float = 0.99,
        damping: float = 1e-2,
        kl_clip: float = 1e-3,
        inverse_every: int = 10,
        scale_trust_region: bool = True,
        normalize_advantage: bool = False,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            n_steps=n_steps,
            gamma=gamma,
            gae_lambda=gae_lambda,
            ent_coef=ent_coef,
            vf_coef=vf_coef,
            use_rms_prop=False,
            normalize_advantage=normalize_advantage,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        self.vf_fisher_coef = float(vf_fisher_coef)
        self.kfac_kwargs: dict[str, Any] = dict(
            momentum=momentum,
            stat_decay=stat_decay,
            damping=damping,
            kl_clip=kl_clip,
            inverse_every=inverse_every,
            scale_trust_region=scale_trust_region,
        )
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        super()._setup_model()
        # Replace the policy's optimiser; SB3's load() then restores its state (factors, momentum)
        self.policy.optimizer = KFACOptimizer(
            self.policy, lr=self.lr_schedule(1.0), **self.kfac_kwargs
        )

    def train(self) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)  # Eq. 1 sets K-FAC's eta_max
        optimizer: KFACOptimizer = self.policy.optimizer
        for rollout_data in self.rollout_buffer.get(batch_size=None):
            actions = rollout_data.actions
            if isinstance(self.action_space, spaces.Discrete):
                actions = actions.long().flatten()
            values, log_prob, entropy = self.policy.evaluate_actions(
                rollout_data.observations, actions
            )
            values = values.flatten()
            advantages = rollout_data.advantages
            if self.normalize_advantage:
                advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
            policy_loss = -(advantages * log_prob).mean()
            value_loss = F.mse_loss(rollout_data.returns, values)
            entropy_loss = -torch.mean(-log_prob) if entropy is None else -torch.mean(entropy)
            loss = policy_loss + self.ent_coef * entropy_loss + self.vf_coef * value_loss

            # Fisher pass: NLL of samples of the model's own predictive distributions
            sampled_values = (values + torch.randn_like(values)).detach()
            fisher_loss = -log_prob.mean() + self.vf_fisher_coef * 0.5 * (
                (values - sampled_values).pow(2).mean()
            )
            optimizer.zero_grad()
            with optimizer.record_stats():
                fisher_loss.backward(retain_graph=True)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()

        explained_var = explained_variance(
            self.rollout_buffer.values.flatten(), self.rollout_buffer.returns.flatten()
        )
        self._n_updates += 1
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/explained_variance", explained_var)
        self.logger.record("train/entropy_loss", entropy_loss.item())
        self.logger.record("train/policy_loss", policy_loss.item())
        self.logger.record("train/value_loss", value_loss.item())
        # the K-FAC optimiser keeps its counters under a string key (see KFACOptimizer.__init__)
        kfac_state = optimizer.state["kfac"]  # type: ignore[index]
        self.logger.record("train/kfac_nu", kfac_state.get("nu", 1.0))
