"""qp-diverse: rewards diversity where the paper's squared objective rewards sameness (L ~ 0)."""

from __future__ import annotations

import numpy as np
import pytest

from trainer.selection.objective import (
    DIVERSE_RIDGE,
    b_matrix,
    b_vectors,
    diverse_weights,
    diversity_scores,
    error_cooccurrence,
    select,
    solve_weights,
    top_m,
)
from trainer.selection.qp import solve_simplex_qp
from trainer.types import ActionDistribution, SnapshotEvaluation


def near_duplicates_and_one_divergent(n_states: int = 6) -> np.ndarray:
    """KL (M=3, M, K): members 0 and 1 almost the same policy, member 2 far from both."""
    kl = np.zeros((3, 3, n_states))
    kl[0, 1] = kl[1, 0] = 1e-3
    kl[0, 2] = kl[2, 0] = 2.0
    kl[1, 2] = kl[2, 1] = 2.5
    return kl


def test_prefers_the_divergent_member_where_qp_picks_the_near_duplicate() -> None:
    kl = near_duplicates_and_one_divergent()
    L = np.zeros((3, kl.shape[2]))  # no error counts (Eq. 4): b = -beta * KL
    w_qp = solve_weights(b_matrix(b_vectors(L, kl, 1.0)))
    w_div, gradient = diverse_weights(L, kl.mean(axis=2), 1.0)
    for w in (w_qp, w_div):
        assert w.min() >= 0.0 and w.sum() == pytest.approx(1.0, abs=1e-12)
    # the paper's (w.b)^2: the least divergent member; qp-diverse: the most divergent one
    # b is constant over states here, so (w.b)^2 is least at the vertex of the smallest |b_i|
    np.testing.assert_allclose(w_qp, [1.0, 0.0, 0.0], atol=1e-9)
    assert top_m(w_qp, 1) == [0] and top_m(w_div, 1, gradient) == [2]
    assert top_m(w_div, 2, gradient) == [1, 2]  # 1 is the farther of the near-duplicates from 2
    assert w_div[2] > w_div[1] > w_div[0]


def test_select_end_to_end_on_synthetic_snapshots() -> None:
    """The same through select(): Gaussian members, errors below T_err everywhere (L = 0)."""
    n_states = 8
    means = [0.0, 0.01, 1.5]  # member 2 acts far from the near-duplicates 0 and 1
    evaluations = [
        SnapshotEvaluation(
            np.full((n_states, 1), np.tanh(mu)),
            ActionDistribution(
                "gaussian", mean=np.full((n_states, 1), mu), log_std=np.full((n_states, 1), -1.0)
            ),
            np.full(n_states, 0.1),
        )
        for mu in means
    ]
    common = {"returns": [0.0] * 3, "m": 1, "discrete": False, "t_err": 1.0}
    common |= {"low": -np.ones(1), "high": np.ones(1)}
    qp = select(evaluations, selector="qp", **common)
    diverse = select(evaluations, selector="qp-diverse", **common)
    np.testing.assert_array_equal(qp.error_rate, 0.0)
    assert qp.chosen in ([0], [1]) and diverse.chosen == [2]
    np.testing.assert_allclose(diverse.weights, diverse.w_diverse)
    np.testing.assert_allclose(qp.w_diverse, diverse.w_diverse)  # computed for every selector
    assert diverse.weights.sum() == pytest.approx(1.0) and diverse.weights.min() >= 0.0
    data = diverse.to_json()
    assert data["selector"] == "qp-diverse" and data["ridge"] == DIVERSE_RIDGE
    np.testing.assert_allclose(data["diversity"], diversity_scores(diverse.kl_mean))


def test_ranks_every_member_beyond_the_support() -> None:
    """Members the optimum leaves at w = 0 are ranked by the objective's gradient, so the chosen
    sets are nested for m = 1..M and follow the diversity (later-wins alone would pick member 3,
    the least divergent, at m = 2)."""
    a = np.array([10.0, 5.0, 1.0, 0.0])
    kl_mean = a[:, None] + a[None, :]  # KL_ik = a_i + a_k: k_i = a_i + (sum(a) - a_i) / 3
    np.fill_diagonal(kl_mean, 0.0)
    scores = diversity_scores(kl_mean)
    np.testing.assert_allclose(scores, a + (a.sum() - a) / 3)
    w, gradient = diverse_weights(np.zeros((4, 5)), kl_mean, beta=1.0)
    assert w[0] == pytest.approx(1.0) and np.allclose(w[1:], 0.0)  # one member in the support
    ranked = [top_m(w, m, gradient) for m in range(1, 5)]
    assert ranked == [[0], [0, 1], [0, 1, 2], [0, 1, 2, 3]]


@pytest.mark.parametrize("n_members", [2, 3, 5])
def test_identical_members_tie_to_the_later_snapshot(n_members: int) -> None:
    L = np.tile(np.array([[1.0, 0.0, 1.0, 0.0]]), (n_members, 1))
    w, gradient = diverse_weights(L, np.zeros((n_members, n_members)), beta=1.0)
    np.testing.assert_allclose(w, 1.0 / n_members, atol=1e-9)
    assert top_m(w, 2, gradient) == [n_members - 2, n_members - 1]


def test_errors_still_count() -> None:
    """Equal diversity: the member whose errors count (L = 1) gets the least weight."""
    L = np.array([[1.0, 1.0, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
    kl_mean = np.ones((3, 3)) - np.eye(3)
    w, gradient = diverse_weights(L, kl_mean, beta=1.0)
    assert w[0] < w[2] < w[1]
    assert top_m(w, 2, gradient) == [1, 2]


@pytest.mark.parametrize("seed", range(8))
def test_convex_and_optimal(seed: int) -> None:
    """E is PSD (a Gram matrix), E + lambda I positive definite; the solution is the QP's optimum
    and no other feasible point does better."""
    rng = np.random.default_rng(seed)
    n, k_states = int(rng.integers(2, 7)), int(rng.integers(1, 30))
    L = (rng.random((n, k_states)) < 0.4).astype(float)
    kl_mean = rng.exponential(size=(n, n))
    np.fill_diagonal(kl_mean, 0.0)
    E = error_cooccurrence(L)
    assert np.linalg.eigvalsh(E).min() >= -1e-12
    assert np.linalg.eigvalsh(E + DIVERSE_RIDGE * np.eye(n)).min() >= DIVERSE_RIDGE - 1e-12
    beta = float(rng.uniform(0.0, 3.0))
    w, _ = diverse_weights(L, kl_mean, beta)
    P, q = E + DIVERSE_RIDGE * np.eye(n), -beta * diversity_scores(kl_mean)
    np.testing.assert_allclose(w, solve_simplex_qp(P, q))
    best = float(w @ P @ w + q @ w)
    for _ in range(200):
        other = rng.dirichlet(np.full(n, 0.5))
        assert best <= float(other @ P @ other + q @ other) + 1e-12


def test_rejects_a_bad_ridge() -> None:
    with pytest.raises(ValueError, match="ridge lambda must be finite and > 0"):
        diverse_weights(np.zeros((2, 3)), np.zeros((2, 2)), 1.0, ridge=0.0)
