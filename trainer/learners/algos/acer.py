"""ACER for discrete actions (Wang et al. 2017, "Sample efficient actor-critic with experience
replay", Alg. 1-2) as an SB3 ``OffPolicyAlgorithm``.

Each ``train()`` (every ``n_steps`` env steps, SB3's ``train_freq``) makes one on-policy update on
the segment just collected, then ``Poisson(replay_ratio)`` off-policy updates on segments replayed
from a :class:`~trainer.learners.algos.replay.SegmentReplayBuffer`, which stores the behaviour policy's
probabilities mu(.|s). One update (:meth:`ACER.update`) has:

- Retrace targets Q^ret (Eq. 5, :func:`retrace_targets`) with rho_bar = min(1, rho);
- the truncated importance-weighted policy gradient with bias correction (Eq. 9, truncation c);
- the critic loss 0.5 (Q^ret - Q(s, a))^2 and an entropy bonus;
- the efficient trust region (Sec. 3.3, Eq. 12): the gradient g with respect to the policy's
  statistics phi = pi(.|s) is projected as z* = g - max(0, (k.g - delta) / |k|^2) k, with k the
  gradient of KL(pi_avg || pi) with respect to phi, and pi_avg an exponential moving average of
  the policy network (decay ``avg_decay``).

The network (as the paper's, and the OpenAI Baselines one) shares a trunk between the policy
logits and Q(s, .); V(s) = sum_a pi(a|s) Q(s, a). Exported as the categorical head over the
trunk. The learning rate is SB3's ``lr_schedule`` (Eq. 1 applies to the RMSprop optimiser).
"""

from __future__ import annotations

import copy
import itertools
from typing import Any, ClassVar

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.torch_layers import FlattenExtractor, NatureCNN
from torch import Tensor, nn

from trainer.learners.algos.replay import SegmentReplayBuffer, Segments, cut_episodes

EPS = 1e-6


def retrace_targets(
    rewards: Tensor,
    q_taken: Tensor,
    values: Tensor,
    rho_bar: Tensor,
    next_values: Tensor,
    terminated: Tensor,
    ended: Tensor,
    gamma: float,
) -> Tensor:
    """Q^ret of (k, n) segments, computed backwards (Wang et al. 2017, Eq. 5 / Alg. 2).

    Q^ret_t = r_t + gamma * B_t with B_t = rho_bar_{t+1} (Q^ret_{t+1} - Q(s_{t+1}, a_{t+1}))
    + V(s_{t+1}) inside an episode; where the episode stops after t (``ended``) B_t =
    (1 - terminated_t) V(s'_t) (truncations bootstrap), and after the segment's last step
    B_{k-1} = V(s'_{k-1}). ``next_values`` (k, n) is V(s'_t).
    """
    k = rewards.shape[0]
    targets = torch.empty_like(rewards)
    carry = next_values[-1]
    for t in range(k - 1, -1, -1):
        boot = torch.where(ended[t] > 0, (1.0 - terminated[t]) * next_values[t], carry)
        targets[t] = rewards[t] + gamma * boot
        carry = rho_bar[t] * (targets[t] - q_taken[t]) + values[t]
    return targets


def trust_region_direction(g: Tensor, k: Tensor, delta: float) -> Tensor:
    """z* = g - max(0, (k.g - delta) / |k|^2) k per row (Wang et al. 2017, Eq. 12)."""
    adjust = ((k * g).sum(-1) - delta).clamp(min=0.0) / ((k * k).sum(-1) + EPS)
    return g - adjust.unsqueeze(-1) * k


class ACERPolicy(BasePolicy):
    """Shared trunk -> policy logits and Q(s, .); plus the average policy network pi_avg."""

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type = FlattenExtractor,
        features_extractor_kwargs: dict | None = None,
        normalize_images: bool = True,
        optimizer_class: type[torch.optim.Optimizer] = torch.optim.RMSprop,
        optimizer_kwargs: dict | None = None,
    ) -> None:
        if optimizer_kwargs is None and optimizer_class is torch.optim.RMSprop:
            optimizer_kwargs = {"alpha": 0.99, "eps": 1e-5}  # Wang et al. 2017 / Baselines
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            normalize_images=normalize_images,
        )
        if net_arch is None:
            net_arch = [512] if features_extractor_class is NatureCNN else [64, 64]
        self.net_arch, self.activation_fn = list(net_arch), activation_fn
        self.features_extractor = self.make_features_extractor()
        widths = [self.features_extractor.features_dim, *self.net_arch]
        layers: list[nn.Module] = []
        for i, o in itertools.pairwise(widths):
            layers += [nn.Linear(i, o), activation_fn()]
        self.trunk = nn.Sequential(*layers)
        n = int(action_space.n)
        self.action_net = nn.Linear(widths[-1], n)  # policy logits
        self.q_net = nn.Linear(widths[-1], n)  # Q(s, .)
        self.avg_net = nn.ModuleDict(
            {
                "features_extractor": copy.deepcopy(self.features_extractor),
                "trunk": copy.deepcopy(self.trunk),
                "action_net": copy.deepcopy(self.action_net),
            }
        ).requires_grad_(False)
        self.optimizer = self.optimizer_class(
            self.online_parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
        )

    def online_parameters(self) -> list[nn.Parameter]:
        avg = {id(p) for p in self.avg_net.parameters()}
        return [p for p in self.parameters() if id(p) not in avg]

    def forward(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """(policy logits, Q values), each (B, n_actions)."""
        latent = self.trunk(self.features_extractor(self._preprocess(obs)))
        return self.action_net(latent), self.q_net(latent)

    def _preprocess(self, obs: Tensor) -> Tensor:
        """SB3's preprocessing: float, and uint8 images scaled to [0, 1] (normalize_images)."""
        return preprocess_obs(obs, self.observation_space, self.normalize_images)

    def avg_logits(self, obs: Tensor) -> Tensor:
        net = self.avg_net
        x = net["features_extractor"](self._preprocess(obs))
        return net["action_net"](net["trunk"](x))

    @torch.no_grad()
    def update_average(self, decay: float) -> None:
        """theta_avg <- decay theta_avg + (1 - decay) theta (Wang et al. 2017, Sec. 3.3)."""
        pairs = [
            (self.avg_net["features_extractor"], self.features_extractor),
            (self.avg_net["trunk"], self.trunk),
            (self.avg_net["action_net"], self.action_net),
        ]
        for avg, online in pairs:
            for pa, po in zip(avg.parameters(), online.parameters(), strict=True):
                pa.mul_(decay).add_(po, alpha=1.0 - decay)

    def _predict(self, observation: Tensor, deterministic: bool = True) -> Tensor:
        logits, _ = self(observation)
        if deterministic:
            return logits.argmax(dim=1)
        return torch.distributions.Categorical(logits=logits).sample()

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            lr_schedule=self._dummy_schedule,
            optimizer_class=self.optimizer_class,
            optimizer_kwargs=self.optimizer_kwargs,
            features_extractor_class=self.features_extractor_class,
            features_extractor_kwargs=self.features_extractor_kwargs,
        )
        return data


class ACERCnnPolicy(ACERPolicy):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("features_extractor_class", NatureCNN)
        super().__init__(*args, **kwargs)


class ACER(OffPolicyAlgorithm):
    """ACER; defaults as Wang et al. 2017 / OpenAI Baselines' Atari settings.

    Args: ``n_steps`` segment length k (also the update period); ``buffer_size`` replay size in
    transitions (all envs); ``replay_ratio`` mean of the Poisson number of replayed updates per
    on-policy one; ``replay_start`` transitions stored before replay starts; ``c`` importance
    weight truncation; ``delta`` trust-region size; ``avg_decay`` of pi_avg; ``q_coef``,
    ``ent_coef`` loss weights; ``trust_region`` off gives plain truncated-IS ACER.
    """

    policy_aliases: ClassVar[dict[str, type]] = {
        "MlpPolicy": ACERPolicy,
        "CnnPolicy": ACERCnnPolicy,
    }

    def __init__(
        self,
        policy: str | type[ACERPolicy],
        env: Any,
        learning_rate: Any = 7e-4,
        n_steps: int = 20,
        buffer_size: int = 50_000,
        replay_ratio: float = 4.0,
        replay_start: int = 10_000,
        gamma: float = 0.99,
        c: float = 10.0,
        delta: float = 1.0,
        avg_decay: float = 0.99,
        q_coef: float = 0.5,
        ent_coef: float = 0.01,
        max_grad_norm: float = 10.0,
        trust_region: bool = True,
        learning_starts: int = 0,
        policy_kwargs: dict | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        super().__init__(
            policy,
            env,
            learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=n_steps,
            gamma=gamma,
            train_freq=(n_steps, "step"),
            gradient_steps=1,
            replay_buffer_class=SegmentReplayBuffer,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            sde_support=False,
            support_multi_env=True,
            supported_action_spaces=(spaces.Discrete,),
        )
        self.segment_steps = int(n_steps)
        self.replay_ratio, self.replay_start = float(replay_ratio), int(replay_start)
        self.c, self.delta, self.avg_decay = float(c), float(delta), float(avg_decay)
        self.q_coef, self.ent_coef = float(q_coef), float(ent_coef)
        self.max_grad_norm, self.trust_region = float(max_grad_norm), bool(trust_region)
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        self.replay_buffer_kwargs: dict[str, Any] = {**self.replay_buffer_kwargs, "seed": self.seed}
        super()._setup_model()
        self._rng = np.random.default_rng(self.seed)

    def _setup_learn(self, total_timesteps, *args, **kwargs):
        if self._last_obs is None and self.replay_buffer is not None:
            cut_episodes(self.replay_buffer)  # resumed with fresh envs: no window across
        return super()._setup_learn(total_timesteps, *args, **kwargs)

    def _sample_action(self, learning_starts, action_noise=None, n_envs: int = 1):
        """Sample a ~ pi(.|s) (no random warm-up: mu must be known) and stash mu for the buffer."""
        obs = self.policy.obs_to_tensor(self._last_obs)[0]
        with torch.no_grad():
            logits, _ = self.policy(obs)
            probs = logits.softmax(-1)
            actions = torch.multinomial(probs, 1).squeeze(1).cpu().numpy()
        self.replay_buffer.pending_probs = probs.cpu().numpy()
        return actions, actions

    def update(self, seg: Segments) -> dict[str, float]:
        """One ACER update on (k, n) segments; returns its loss terms for logging."""
        k, n = seg.rewards.shape
        flat = seg.observations.reshape(k * n, *seg.observations.shape[2:])
        logits, q = self.policy(flat)
        probs = logits.softmax(-1)  # phi, the statistics the trust region acts on
        # through phi, so the trust region's d/d phi sees every policy term (as in Baselines)
        log_probs = torch.log(probs + EPS)
        actions = seg.actions.reshape(-1, 1)
        with torch.no_grad():
            next_flat = seg.next_observations.reshape(k * n, *flat.shape[1:])
            next_logits, next_q = self.policy(next_flat)
            next_values = (next_logits.softmax(-1) * next_q).sum(-1).view(k, n)
            values = (probs * q).sum(-1)  # V(s) = sum_a pi Q, (k n,)
            rho = probs / (seg.behaviour_probs.reshape(k * n, -1) + EPS)  # pi / mu
            rho_taken = rho.gather(1, actions).squeeze(1)
            q_ret = retrace_targets(
                seg.rewards,
                q.gather(1, actions).view(k, n),
                values.view(k, n),
                rho_taken.clamp(max=1.0).view(k, n),
                next_values,
                seg.terminated,
                seg.ended,
                self.gamma,
            ).reshape(-1)
        # Eq. 9: truncated importance weight on the taken action + bias correction under pi
        gain_f = log_probs.gather(1, actions).squeeze(1) * (
            rho_taken.clamp(max=self.c) * (q_ret - values)
        )
        correction = ((1.0 - self.c / (rho + EPS)).clamp(min=0.0) * probs).detach()
        gain_bc = (log_probs * (correction * (q - values[:, None])).detach()).sum(-1)
        loss_policy = -(gain_f + gain_bc).mean()
        entropy = -(probs * log_probs).sum(-1).mean()
        loss_q = 0.5 * (q_ret - q.gather(1, actions).squeeze(1)).pow(2).mean()

        self.policy.optimizer.zero_grad()
        policy_objective = loss_policy - self.ent_coef * entropy
        if self.trust_region:
            # Eq. 12 on phi = pi(.|s): g = d(-objective)/d phi per sample, k = d KL(pi_avg||pi)/d phi
            g = torch.autograd.grad(-policy_objective * (k * n), probs, retain_graph=True)[0]
            with torch.no_grad():
                avg_probs = self.policy.avg_logits(flat).softmax(-1)
            z = trust_region_direction(g, -avg_probs / (probs.detach() + EPS), self.delta)
            surrogate = -(probs * z.detach()).sum() / (k * n) + self.q_coef * loss_q
        else:
            surrogate = policy_objective + self.q_coef * loss_q
        surrogate.backward()
        nn.utils.clip_grad_norm_(self.policy.online_parameters(), self.max_grad_norm)
        self.policy.optimizer.step()
        self.policy.update_average(self.avg_decay)
        return {
            "policy_loss": loss_policy.item(),
            "q_loss": loss_q.item(),
            "entropy": entropy.item(),
        }

    def train(self, gradient_steps: int, batch_size: int) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)  # Eq. 1 through SB3's lr_schedule
        buffer: SegmentReplayBuffer = self.replay_buffer
        stats = [self.update(buffer.latest(self.segment_steps, self._vec_normalize_env))]
        stored = (buffer.buffer_size if buffer.full else buffer.pos) * self.n_envs
        if stored >= max(self.replay_start, self.segment_steps * self.n_envs):
            for _ in range(self._rng.poisson(self.replay_ratio)):
                seg = buffer.sample(self.segment_steps, self.n_envs, self._vec_normalize_env)
                stats.append(self.update(seg))
        self._n_updates += len(stats)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        for key in stats[0]:
            self.logger.record(f"train/{key}", float(np.mean([s[key] for s in stats])))

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.optimizer"], []
