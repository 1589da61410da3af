"""KL formulas of the diversity term (Eq. 3/10) against closed forms and numeric integration."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy import integrate, stats
from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution

from trainer.selection.objective import kl_categorical, kl_diag_gaussian, pairwise_kl
from trainer.types import ActionDistribution


def test_gaussian_known_values() -> None:
    assert kl_diag_gaussian([0.0], [0.0], [1.0], [0.0]) == pytest.approx(0.5)
    # KL(N(0,1) || N(0, 2^2)) = log 2 + 1/8 - 1/2
    expected = np.log(2.0) + 1 / 8 - 0.5
    assert kl_diag_gaussian([0.0], [0.0], [0.0], [np.log(2.0)]) == pytest.approx(expected)
    assert kl_diag_gaussian([0.3, -1.0], [0.1, -2.0], [0.3, -1.0], [0.1, -2.0]) == 0.0


@pytest.mark.parametrize(("mp", "sp", "mq", "sq"), [(0.0, 1.0, 1.0, 2.0), (-0.5, 0.3, 0.4, 0.8)])
def test_gaussian_matches_numeric_integration(mp: float, sp: float, mq: float, sq: float) -> None:
    p, q = stats.norm(mp, sp), stats.norm(mq, sq)
    numeric = integrate.quad(lambda x: p.pdf(x) * (p.logpdf(x) - q.logpdf(x)), -30, 30)[0]
    closed = kl_diag_gaussian([mp], [np.log(sp)], [mq], [np.log(sq)])
    assert closed == pytest.approx(numeric, rel=1e-8)


def test_gaussian_sums_over_dimensions_and_broadcasts() -> None:
    rng = np.random.default_rng(0)
    mp, mq = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    lp, lq = rng.normal(size=(5, 3)) * 0.3, rng.normal(size=(5, 3)) * 0.3
    total = kl_diag_gaussian(mp, lp, mq, lq)
    per_dim = sum(
        kl_diag_gaussian(mp[:, [d]], lp[:, [d]], mq[:, [d]], lq[:, [d]]) for d in range(3)
    )
    np.testing.assert_allclose(total, per_dim, rtol=1e-12)
    assert total.shape == (5,)


def test_categorical_closed_form_and_stability() -> None:
    p, q = np.array([0.7, 0.2, 0.1]), np.array([0.1, 0.3, 0.6])
    expected = float((p * np.log(p / q)).sum())
    assert kl_categorical(np.log(p), np.log(q)) == pytest.approx(expected, rel=1e-12)
    # logits are defined up to a constant
    assert kl_categorical(np.log(p) + 100.0, np.log(q) - 7.0) == pytest.approx(expected, rel=1e-10)
    # huge logits (Q-values of a Q-learner) must not overflow
    big = kl_categorical(np.array([1e4, 0.0]), np.array([0.0, 1e4]))
    assert np.isfinite(big) and big == pytest.approx(1e4)
    assert kl_categorical(np.array([[2.0, 1.0]]), np.array([[2.0, 1.0]]))[0] == 0.0


def test_sac_kl_invariant_under_tanh_by_integration() -> None:
    """KL of the squashed densities on (-1, 1) equals the closed form of the pre-tanh Gaussians."""
    (mp, sp), (mq, sq) = (0.4, 0.5), (-0.2, 0.9)

    def squashed_logpdf(y: float, m: float, s: float) -> float:
        x = np.arctanh(y)
        return stats.norm(m, s).logpdf(x) - np.log1p(-(y**2))  # change of variables

    def integrand(y: float) -> float:
        lp, lq = squashed_logpdf(y, mp, sp), squashed_logpdf(y, mq, sq)
        return np.exp(lp) * (lp - lq)

    eps = 1e-12
    numeric = integrate.quad(integrand, -1 + eps, 1 - eps, limit=200)[0]
    closed = kl_diag_gaussian([mp], [np.log(sp)], [mq], [np.log(sq)])
    assert closed == pytest.approx(numeric, rel=1e-6)


def test_sac_kl_invariant_under_tanh_monte_carlo_with_sb3_log_prob() -> None:
    """Monte Carlo KL with SB3's own squashed log-density (tanh correction included)."""
    torch.manual_seed(0)
    mean_p, log_std_p = torch.tensor([[0.3, -0.8]]), torch.tensor([[-0.5, 0.1]])
    mean_q, log_std_q = torch.tensor([[0.0, -0.2]]), torch.tensor([[-0.2, -0.3]])
    p = SquashedDiagGaussianDistribution(2).proba_distribution(mean_p, log_std_p)
    q = SquashedDiagGaussianDistribution(2).proba_distribution(mean_q, log_std_q)
    n = 400_000
    pre = p.distribution.sample((n,)).reshape(n, 2).double()
    actions = torch.tanh(pre)
    log_p = p.log_prob(actions.float(), gaussian_actions=pre.float()).double()
    log_q = q.log_prob(actions.float(), gaussian_actions=pre.float()).double()
    estimate = (log_p - log_q).mean().item()
    stderr = (log_p - log_q).std().item() / np.sqrt(n)
    closed = kl_diag_gaussian(mean_p.numpy(), log_std_p.numpy(), mean_q.numpy(), log_std_q.numpy())
    assert abs(estimate - float(closed[0])) < 5 * stderr + 1e-3


def test_pairwise_matrix() -> None:
    rng = np.random.default_rng(1)
    logits = [rng.normal(size=(6, 4)) for _ in range(3)]
    kl = pairwise_kl([ActionDistribution("categorical", logits=x) for x in logits])
    assert kl.shape == (3, 3, 6)
    np.testing.assert_array_equal(kl[np.arange(3), np.arange(3)], 0.0)
    np.testing.assert_allclose(kl[0, 2], kl_categorical(logits[0], logits[2]))
    assert not np.allclose(kl[0, 2], kl[2, 0])  # KL is not symmetric
    means = [rng.normal(size=(6, 2)) for _ in range(4)]
    stds = [rng.normal(size=(6, 2)) * 0.2 for _ in range(4)]
    gaussians = [
        ActionDistribution("gaussian", mean=m, log_std=s) for m, s in zip(means, stds, strict=True)
    ]
    kl = pairwise_kl(gaussians)
    assert kl.shape == (4, 4, 6)
    np.testing.assert_allclose(kl[3, 1], kl_diag_gaussian(means[3], stds[3], means[1], stds[1]))
    # a shared log_std of shape (d,) broadcasts over states
    shared = [ActionDistribution("gaussian", mean=m, log_std=np.zeros(2)) for m in means]
    np.testing.assert_allclose(
        pairwise_kl(shared)[0, 1], 0.5 * ((means[0] - means[1]) ** 2).sum(axis=1)
    )


def test_pairwise_rejects_mixed_kinds() -> None:
    dists = [
        ActionDistribution("categorical", logits=np.zeros((2, 2))),
        ActionDistribution("gaussian", mean=np.zeros((2, 1)), log_std=np.zeros((2, 1))),
    ]
    with pytest.raises(ValueError, match="different distribution kinds"):
        pairwise_kl(dists)
