"""Unit tests of the pieces against hand computations: C51 projection, n-step returns, PER, the
sum tree, Retrace targets, the ACER trust region and K-FAC factors."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces
from torch import nn

from trainer.learners.algos.acer import retrace_targets, trust_region_direction
from trainer.learners.algos.kfac import KFACOptimizer
from trainer.learners.algos.rainbow_net import NoisyLinear, project_distribution
from trainer.learners.algos.replay import (
    PrioritizedNStepReplayBuffer,
    SumTree,
    importance_weights,
    n_step_targets,
)


def test_c51_projection_hand_example():
    support = torch.tensor([0.0, 1.0, 2.0])
    probs = torch.tensor([[0.2, 0.3, 0.5], [0.2, 0.3, 0.5]])
    # row 0: Tz = 0.5 + z = [0.5, 1.5, 2.5 -> 2]; 0.5 splits 0.1/0.1, 1.5 splits 0.15/0.15
    # row 1: Tz = 0.5 z = [0, 0.5, 1] (gamma 0.5, r 0, on atoms and between)
    target = project_distribution(
        probs, torch.tensor([0.5, 0.0]), torch.tensor([1.0, 0.5]), support
    )
    expected = torch.tensor([[0.1, 0.25, 0.65], [0.2 + 0.15, 0.15 + 0.5, 0.0]])
    torch.testing.assert_close(target, expected)
    torch.testing.assert_close(target.sum(1), torch.ones(2))


def test_c51_projection_terminal_puts_mass_on_reward():
    support = torch.linspace(-2.0, 2.0, 5)
    probs = torch.full((1, 5), 0.2)
    target = project_distribution(probs, torch.tensor([1.0]), torch.tensor([0.0]), support)
    torch.testing.assert_close(target, torch.tensor([[0.0, 0.0, 0.0, 1.0, 0.0]]))


def test_n_step_targets_hand_computation():
    gamma = 0.5
    rewards = np.array([[1.0, 2.0, 4.0], [1.0, 2.0, 4.0], [1.0, 2.0, 4.0]])
    terminated = np.array([[0, 0, 0], [0, 1, 0], [0, 0, 0]], bool)
    ended = np.array([[0, 0, 0], [0, 1, 0], [1, 0, 0]], bool)  # row 2: truncated after step 0
    returns, discounts, last = n_step_targets(rewards, terminated, ended, gamma)
    np.testing.assert_allclose(returns, [1 + 0.5 * 2 + 0.25 * 4, 1 + 0.5 * 2, 1.0])
    np.testing.assert_allclose(discounts, [0.125, 0.0, 0.5])
    np.testing.assert_array_equal(last, [2, 1, 0])


def test_sum_tree_sums_and_find():
    tree = SumTree(5)  # padded to 8 leaves
    tree.update(np.arange(5), np.array([1.0, 0.0, 3.0, 2.0, 4.0]))
    assert tree.capacity == 8 and tree.total == 10.0
    prefixes = np.array([0.0, 0.99, 1.0, 3.99, 4.0, 5.99, 6.0, 9.99])
    np.testing.assert_array_equal(tree.find(prefixes), [0, 0, 2, 2, 3, 3, 4, 4])
    tree.update(np.array([4]), np.array([0.0]))
    assert tree.total == 6.0


def test_sum_tree_sampling_frequencies_match_priorities():
    tree = SumTree(4)
    tree.update(np.arange(4), np.array([1.0, 2.0, 3.0, 4.0]))
    rng = np.random.default_rng(0)
    counts = np.bincount(np.concatenate([tree.sample(40, rng) for _ in range(2000)]), minlength=4)
    np.testing.assert_allclose(counts / counts.sum(), [0.1, 0.2, 0.3, 0.4], atol=0.01)


def test_per_probabilities_and_importance_weights_hand_computation():
    space = spaces.Box(-1, 1, (1,))
    buffer = PrioritizedNStepReplayBuffer(
        4, space, spaces.Discrete(2), device="cpu", n_steps=1, alpha=0.5, priority_eps=0.0
    )
    for i in range(4):
        buffer.add(
            np.zeros((1, 1)), np.zeros((1, 1)), np.array([0]), np.array([i]), np.array([0]), [{}]
        )
    buffer.update_priorities(np.arange(4), np.array([1.0, 4.0, 9.0, 16.0]))
    # p^alpha = [1, 2, 3, 4] -> P = [0.1, 0.2, 0.3, 0.4]
    np.testing.assert_allclose(
        buffer.tree.leaves(np.arange(4)) / buffer.tree.total, [0.1, 0.2, 0.3, 0.4]
    )
    weights = importance_weights(np.array([0.1, 0.4]), 4, beta=0.5)
    # (4 * 0.1)^-0.5 = 1.5811, (4 * 0.4)^-0.5 = 0.7906 -> normalised by the maximum
    np.testing.assert_allclose(weights, [1.0, 0.5])
    batch = buffer.sample(4, beta=1.0)
    probs = np.array([0.1, 0.2, 0.3, 0.4])[batch.indices]
    expected = (4 * probs) ** -1.0
    np.testing.assert_allclose(batch.weights.numpy(), expected / expected.max(), rtol=1e-6)
    assert buffer.max_priority == 16.0


def test_per_buffer_n_step_window_stops_at_episode_end_and_newest_step():
    space = spaces.Box(-10, 10, (1,))
    buffer = PrioritizedNStepReplayBuffer(
        8, space, spaces.Discrete(2), device="cpu", n_steps=3, gamma=0.5
    )
    dones = [0, 1, 0, 0]
    for t in range(4):
        obs, nxt = np.array([[t]], np.float32), np.array([[t + 0.5]], np.float32)
        buffer.add(obs, nxt, np.array([0]), np.array([1.0]), np.array([dones[t]]), [{}])
    buffer.update_priorities(np.arange(4), np.array([1e9, 0.0, 0.0, 1.0]))
    batch = buffer.sample(1)
    assert batch.indices[0] == 0  # t = 0: r0 + 0.5 r1, terminal after step 1
    assert batch.returns.item() == pytest.approx(1.5) and batch.discounts.item() == 0.0
    buffer.update_priorities(np.arange(4), np.array([0.0, 0.0, 1e9, 0.0]))
    batch = buffer.sample(1)  # t = 2: only t = 3 follows (newest), bootstrap from next_obs[3]
    assert batch.indices[0] == 2
    assert batch.returns.item() == pytest.approx(1.5) and batch.discounts.item() == 0.25
    assert batch.next_observations.item() == 3.5


def test_retrace_targets_hand_computation():
    gamma = 0.9
    rewards = torch.tensor([[1.0], [2.0]])
    q = torch.tensor([[0.5], [1.0]])
    v = torch.tensor([[0.4], [0.8]])
    rho_bar = torch.tensor([[0.5], [0.7]])
    next_v = torch.tensor([[9.0], [3.0]])  # next_v[0] is unused inside an episode
    zeros = torch.zeros(2, 1)
    out = retrace_targets(rewards, q, v, rho_bar, next_v, zeros, zeros, gamma)
    q1 = 2 + 0.9 * 3.0  # 4.7
    q0 = 1 + 0.9 * (0.7 * (q1 - 1.0) + 0.8)  # 1 + 0.9 * 3.39
    torch.testing.assert_close(out, torch.tensor([[q0], [q1]]))
    ended = torch.tensor([[1.0], [0.0]])
    terminal = retrace_targets(rewards, q, v, rho_bar, next_v, ended, ended, gamma)
    truncated = retrace_targets(rewards, q, v, rho_bar, next_v, zeros, ended, gamma)
    assert terminal[0].item() == pytest.approx(1.0)
    assert truncated[0].item() == pytest.approx(1 + 0.9 * 9.0)


def test_trust_region_direction():
    g = torch.tensor([[1.0, 0.0], [1.0, 1.0]])
    k = torch.tensor([[1.0, 0.0], [0.0, -1.0]])
    z = trust_region_direction(g, k, delta=0.5)
    # row 0: k.g = 1 > 0.5 -> g - 0.5 k; row 1: k.g = -1 <= delta -> unchanged
    torch.testing.assert_close(z, torch.tensor([[0.5, 0.0], [1.0, 1.0]]), atol=1e-5, rtol=0)


def test_kfac_factors_equal_empirical_covariances():
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(3, 4), nn.Tanh(), nn.Linear(4, 2))
    opt = KFACOptimizer(net, stat_decay=0.9)
    x = torch.randn(6, 3)
    targets = torch.randn(6, 2)

    def per_sample_loss(out):
        return 0.5 * ((out - targets) ** 2).sum(1)  # (N,)

    with opt.record_stats():
        per_sample_loss(net(x)).mean().backward()
    # expected: a with a trailing 1, g_n = d l_n / d s_n from one per-sample backward each
    h = torch.tanh(net[0](x)).detach()
    for layer, a in ((net[0], x), (net[2], h)):
        a1 = torch.cat([a, torch.ones(6, 1)], 1)
        torch.testing.assert_close(opt.state[layer.weight]["A"], a1.T @ a1 / 6)
    grads = {0: [], 2: []}
    for n in range(6):
        s0 = net[0](x[n : n + 1])
        s0.retain_grad()
        s2 = net[2](torch.tanh(s0))
        s2.retain_grad()
        (0.5 * ((s2 - targets[n]) ** 2).sum()).backward()
        grads[0].append(s0.grad[0].clone())
        grads[2].append(s2.grad[0].clone())
    for i in (0, 2):
        g = torch.stack(grads[i])
        torch.testing.assert_close(opt.state[net[i].weight]["G"], g.T @ g / 6)
    # a second recorded pass is a running average with decay 0.9
    first = opt.state[net[2].weight]["A"].clone()
    x2 = torch.randn(6, 3)
    with opt.record_stats():
        per_sample_loss(net(x2)).mean().backward()
    h2 = torch.cat([torch.tanh(net[0](x2)).detach(), torch.ones(6, 1)], 1)
    torch.testing.assert_close(opt.state[net[2].weight]["A"], 0.9 * first + 0.1 * h2.T @ h2 / 6)


def test_kfac_step_is_natural_gradient_scaled_by_trust_region():
    torch.manual_seed(0)
    layer = nn.Linear(2, 1, bias=False)
    opt = KFACOptimizer(layer, lr=0.1, momentum=0.0, damping=0.0, kl_clip=1e9)
    x = torch.tensor([[1.0, 0.0], [0.0, 2.0]])
    with opt.record_stats():
        layer(x).sum().div(2).backward()  # grad wrt s_n = 1/2 -> g_n = 1, G = 1; A = diag(0.5, 2)
    opt.zero_grad()
    layer(x).sum().div(2).backward()  # dW = [0.5, 1.0]
    before = layer.weight.detach().clone()
    opt.step()
    # natural gradient G^-1 dW A^-1 = [0.5 / 0.5, 1.0 / 2] = [1, 0.5]; step lr * that
    torch.testing.assert_close(before - layer.weight.detach(), torch.tensor([[0.1, 0.05]]))
    assert opt.state["kfac"]["nu"] == 1.0


def test_noisy_linear_mean_weights_without_noise():
    layer = NoisyLinear(3, 2, sigma0=0.5)
    x = torch.randn(4, 3)
    layer.reset_noise()
    torch.testing.assert_close(layer(x, noise=False), x @ layer.weight.T + layer.bias)
    assert not torch.allclose(layer(x, noise=True), layer(x, noise=False))


def test_per_buffer_survives_the_trainers_save_and_load(tmp_path):
    from trainer.snapshots.store import load_replay_buffer, save_replay_buffer

    space = spaces.Box(-1, 1, (1,))
    buffer = PrioritizedNStepReplayBuffer(16, space, spaces.Discrete(2), device="cpu", n_envs=2)
    for i in range(5):
        obs = np.full((2, 1), i, np.float32)
        buffer.add(obs, obs, np.array([0, 1]), np.array([1.0, 2.0]), np.array([0, 0]), [{}, {}])
    buffer.update_priorities(np.arange(10), np.arange(1.0, 11.0))
    save_replay_buffer(buffer, tmp_path / "replay.npz")
    fresh = PrioritizedNStepReplayBuffer(16, space, spaces.Discrete(2), device="cpu", n_envs=2)
    load_replay_buffer(fresh, tmp_path / "replay.npz")
    fresh.sample(4)  # rebuilds the sum tree from the saved priorities
    assert fresh.tree.total == pytest.approx(buffer.tree.total)
    assert fresh.max_priority == pytest.approx(buffer.max_priority)


def test_cut_episodes_truncates_the_newest_step():
    from trainer.learners.algos.replay import cut_episodes

    space = spaces.Box(-1, 1, (1,))
    buffer = PrioritizedNStepReplayBuffer(8, space, spaces.Discrete(2), device="cpu", n_steps=3)
    for done in (0, 0):
        buffer.add(
            np.zeros((1, 1)),
            np.ones((1, 1)),
            np.array([0]),
            np.array([1.0]),
            np.array([done]),
            [{}],
        )
    cut_episodes(buffer)
    assert buffer.dones[1, 0] == 1.0 and buffer.timeouts[1, 0] == 1.0 and buffer.dones[0, 0] == 0.0
