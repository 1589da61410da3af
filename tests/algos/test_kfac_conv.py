"""K-FAC for conv layers (KFC, Grosse & Martens 2016) in ACKTR: the factors against explicit
patch and per-sample-gradient sums, the step against a dense (A (x) G + damping)^-1 solve, and a
real ACKTR run on image observations that preconditions its Nature-CNN conv layers."""

from __future__ import annotations

import pytest
import torch
from stable_baselines3.common.vec_env import DummyVecEnv
from torch import nn

from tests.algos.image_env import BlockImageEnv
from trainer.learners.algos import ACKTR
from trainer.learners.algos.kfac import KFACOptimizer

torch.set_num_threads(1)

# non-square kernel, unequal strides and padding: the patch order and the location count matter
CONV = dict(in_channels=2, out_channels=3, kernel_size=(2, 3), stride=(2, 1), padding=(1, 0))


def explicit_patches(x: torch.Tensor, conv: nn.Conv2d) -> torch.Tensor:
    """(N, C, H, W) -> (N, T, C kh kw + 1): each output location's input patch, by slicing."""
    (kh, kw), (sh, sw), (ph, pw) = conv.kernel_size, conv.stride, conv.padding
    padded = nn.functional.pad(x, (pw, pw, ph, ph))
    oh, ow = (padded.shape[2] - kh) // sh + 1, (padded.shape[3] - kw) // sw + 1
    rows = [
        padded[:, :, i * sh : i * sh + kh, j * sw : j * sw + kw].reshape(x.shape[0], -1)
        for i in range(oh)
        for j in range(ow)
    ]
    patches = torch.stack(rows, dim=1)  # (N, T, C kh kw)
    return torch.cat([patches, torch.ones(*patches.shape[:2], 1)], dim=2)


def per_sample_loss(out: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return 0.5 * ((torch.tanh(out) - target) ** 2).flatten(1).sum(1)  # (N,)


def tiny_conv_problem():
    torch.manual_seed(0)
    conv = nn.Conv2d(**CONV)
    x = torch.randn(5, 2, 4, 5)
    target = torch.randn_like(conv(x)).detach()
    return conv, x, target


def test_conv_factors_are_patch_and_output_gradient_covariances():
    conv, x, target = tiny_conv_problem()
    opt = KFACOptimizer(conv)
    assert opt.layers == [conv]
    with opt.record_stats():
        per_sample_loss(conv(x), target).mean().backward()
    state = opt.state[conv.weight]
    fan_in = 2 * 2 * 3 + 1
    assert state["A"].shape == (fan_in, fan_in) and state["G"].shape == (3, 3)
    # A: the mean over samples and output locations of patch outer products
    patches = explicit_patches(x, conv)  # (5, T, 13)
    n, t = patches.shape[:2]
    assert t == conv(x).shape[2] * conv(x).shape[3] == 3 * 3
    flat = patches.reshape(n * t, -1)
    torch.testing.assert_close(state["A"], flat.T @ flat / (n * t))
    # G: (1/N) sum_n sum_t g_nt g_nt^T, g_n the gradient of sample n's own loss
    grads = []
    for k in range(n):
        out = conv(x[k : k + 1])
        out.retain_grad()
        per_sample_loss(out, target[k : k + 1]).sum().backward()
        grads.append(out.grad[0].flatten(1).T)  # (T, out)
    g = torch.cat(grads)
    torch.testing.assert_close(state["G"], g.T @ g / n)


def test_conv_step_is_the_dense_kronecker_solve():
    conv, x, target = tiny_conv_problem()
    damping, lr = 0.1, 0.1
    opt = KFACOptimizer(conv, lr=lr, momentum=0.0, damping=damping, kl_clip=1e9)
    with opt.record_stats():
        per_sample_loss(conv(x), target).mean().backward()
    opt.zero_grad()
    (per_sample_loss(conv(x), target).mean() * 3.0).backward()  # another loss than the Fisher's
    grad = torch.cat([conv.weight.grad.reshape(3, -1), conv.bias.grad[:, None]], 1).double()
    a, g = (opt.state[conv.weight][k].double() for k in ("A", "G"))
    # row-major vec: (G (x) A) vec(X) = vec(G X A), so this is (A (x) G + damping)^-1 vec(dW)
    dense = torch.kron(g, a) + damping * torch.eye(g.shape[0] * a.shape[0], dtype=torch.float64)
    expected = torch.linalg.solve(dense, grad.reshape(-1)).reshape(grad.shape)
    before = (conv.weight.detach().clone(), conv.bias.detach().clone())
    opt.step()
    assert opt.state["kfac"]["nu"] == 1.0
    step = torch.cat(
        [
            (before[0] - conv.weight.detach()).reshape(3, -1),
            (before[1] - conv.bias.detach())[:, None],
        ],
        1,
    )
    torch.testing.assert_close(step.double(), lr * expected, rtol=1e-4, atol=1e-7)
    # not the plain gradient step
    assert not torch.allclose(step.double(), lr * grad, rtol=0.05)


def test_grouped_conv_is_refused():
    with pytest.raises(ValueError, match="groups=1"):
        KFACOptimizer(nn.Conv2d(4, 4, 3, groups=2))


def test_acktr_on_images_preconditions_its_conv_layers():
    env = DummyVecEnv([BlockImageEnv, BlockImageEnv])
    env.seed(0)
    damping = 1e-2
    model = ACKTR(
        "CnnPolicy",
        env,
        n_steps=8,
        damping=damping,
        seed=0,
        device="cpu",
        policy_kwargs={"net_arch": [], "features_extractor_kwargs": {"features_dim": 32}},
    )
    opt: KFACOptimizer = model.policy.optimizer
    convs = [m for m in model.policy.features_extractor.cnn if isinstance(m, nn.Conv2d)]
    assert len(convs) == 3 and all(any(c is layer for layer in opt.layers) for c in convs)
    before = [(c.weight.detach().clone(), c.bias.detach().clone()) for c in convs]
    model.learn(16)  # one rollout of 2 envs x 8 steps: one K-FAC update
    assert model._n_updates == 1
    group, nu = opt.param_groups[0], opt.state["kfac"]["nu"]
    fan_ins = [2 * 8 * 8 + 1, 32 * 4 * 4 + 1, 64 * 3 * 3 + 1]
    for conv, (w0, b0), fan_in in zip(convs, before, fan_ins, strict=True):
        state = opt.state[conv.weight]
        out = conv.out_channels
        assert state["A"].shape == (fan_in, fan_in) and state["G"].shape == (out, out)
        # the first momentum step is p -= lr (1 - momentum) nu u: recover the update u
        delta = torch.cat(
            [(w0 - conv.weight.detach()).reshape(out, -1), (b0 - conv.bias.detach())[:, None]], 1
        )
        u = delta.double() / (group["lr"] * (1 - group["momentum"]) * nu)
        grad = torch.cat([conv.weight.grad.reshape(out, -1), conv.bias.grad[:, None]], 1).double()
        a, g = state["A"].double(), state["G"].double()
        # u is the natural gradient: (A (x) G + damping) vec(u) = vec(grad), i.e. G u A + d u = grad
        residual = g @ u @ a + damping * u - grad
        assert residual.norm() <= 1e-3 * grad.norm()
        # ... and not the plain (SGD) gradient
        cosine = (u * grad).sum() / (u.norm() * grad.norm())
        assert cosine < 0.99
