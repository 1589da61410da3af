"""solve_weights (Eq. 8) and solve_simplex_qp (with a linear term, qp-diverse's) against an exact
active-set enumeration; top_m's tie rule."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from trainer.selection.objective import b_matrix, solve_weights, top_m
from trainer.selection.qp import solve_simplex_qp


def enumerate_qp(B: np.ndarray, q: np.ndarray | None = None) -> float:
    """min wᵀBw (+ qᵀw) on the simplex by brute force: the KKT point of every support, feasible
    ones only.

    The optimum of minimal support is the unique minimiser on its face's affine hull, so lstsq on
    that support finds it; taking the least objective over all feasible supports is exact.
    """
    n = B.shape[0]
    q = np.zeros(n) if q is None else q
    best = np.inf
    for size in range(1, n + 1):
        for support in itertools.combinations(range(n), size):
            idx = list(support)
            kkt = np.zeros((size + 1, size + 1))
            kkt[:size, :size] = 2.0 * B[np.ix_(idx, idx)]
            kkt[:size, size] = -1.0
            kkt[size, :size] = 1.0
            rhs = np.zeros(size + 1)
            rhs[:size] = -q[idx]
            rhs[size] = 1.0
            sol = np.linalg.lstsq(kkt, rhs, rcond=None)[0]
            if np.linalg.norm(kkt @ sol - rhs) > 1e-9 or sol[:size].min() < -1e-12:
                continue
            w = np.zeros(n)
            w[idx] = sol[:size]
            best = min(best, float(w @ B @ w + q @ w))
    return best


def random_psd(rng: np.random.Generator, n: int, rank: int, scale: float = 1.0) -> np.ndarray:
    factor = rng.normal(size=(n, rank)) * rng.uniform(0.1, 3.0, size=(1, rank))
    factor += rng.normal(size=(n, 1))  # a shared component, as snapshots of one run have
    return scale * factor @ factor.T / rank


def check_optimal(B: np.ndarray, w: np.ndarray) -> None:
    assert w.shape == (B.shape[0],)
    assert np.isfinite(w).all()
    assert w.min() >= 0.0
    assert abs(w.sum() - 1.0) <= 1e-12
    best = enumerate_qp(B)
    got = float(w @ B @ w)
    assert got <= best + 1e-9 * abs(best) + 1e-13 * np.abs(B).max(), (got, best)


CASES = [
    (n, rank, seed)
    for n in range(2, 9)
    for rank in (n, n + 3, 1, max(1, n // 2))
    for seed in range(4)
]


@pytest.mark.parametrize(("n", "rank", "seed"), CASES)
def test_matches_enumeration_full_rank_and_rank_deficient(n: int, rank: int, seed: int) -> None:
    rng = np.random.default_rng(1000 * n + 10 * rank + seed)
    B = random_psd(rng, n, rank)
    check_optimal(B, solve_weights(B))


@pytest.mark.parametrize("scale", [1e-12, 1e-6, 1.0, 1e6, 1e9])
def test_scale_invariant(scale: float) -> None:
    rng = np.random.default_rng(7)
    B = random_psd(rng, 6, 3)
    w = solve_weights(scale * B)
    check_optimal(scale * B, w)
    np.testing.assert_allclose(w, solve_weights(B), atol=1e-7)


@pytest.mark.parametrize("n", range(1, 9))
def test_zero_matrix_gives_uniform(n: int) -> None:
    w = solve_weights(np.zeros((n, n)))
    np.testing.assert_array_equal(w, np.full(n, 1.0 / n))


@pytest.mark.parametrize("n", range(2, 9))
def test_identical_snapshots(n: int) -> None:
    """All b_i equal: B = c 11ᵀ, every w on the simplex is optimal; the answer is still clean."""
    b = np.tile(np.array([[1.0, -0.5, 2.0]]), (n, 1))
    B = b_matrix(b)
    w = solve_weights(B)
    check_optimal(B, w)
    np.testing.assert_allclose(w, np.full(n, 1.0 / n), atol=1e-9)  # symmetric problem, symmetric w


@pytest.mark.parametrize("seed", range(10))
def test_few_states_and_duplicates(seed: int) -> None:
    """K < M states and duplicated snapshots (repeated rows of b): singular B."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 9))
    b = rng.normal(size=(n, int(rng.integers(1, 3))))
    b[rng.integers(0, n)] = b[0]
    b[rng.integers(0, n)] = 0.0  # a snapshot with b = 0 everywhere makes the optimum 0
    B = b_matrix(b)
    w = solve_weights(B)
    check_optimal(B, w)


def test_known_solution() -> None:
    # diag(a): w_i proportional to 1/a_i
    B = np.diag([1.0, 2.0, 4.0])
    np.testing.assert_allclose(solve_weights(B), np.array([4, 2, 1]) / 7, atol=1e-12)
    # an entry of the optimum at the bound: w = (1, 0)
    B = np.array([[1.0, 2.0], [2.0, 5.0]])
    np.testing.assert_allclose(solve_weights(B), [1.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("bad", [np.zeros((2, 3)), np.zeros((0, 0)), np.array([[np.nan]])])
def test_rejects_bad_matrices(bad: np.ndarray) -> None:
    with pytest.raises(ValueError):
        solve_weights(bad)


def test_top_m_largest_and_ties_to_later() -> None:
    assert top_m(np.array([0.1, 0.5, 0.4]), 2) == [1, 2]
    assert top_m(np.array([0.5, 0.25, 0.25]), 2) == [0, 2]
    assert top_m(np.array([0.25, 0.25, 0.25, 0.25]), 2) == [2, 3]
    assert top_m(np.array([0.3, 0.3 - 1e-12, 0.4]), 2) == [1, 2]  # within tolerance: tie
    assert top_m(np.array([0.3, 0.3 - 1e-6, 0.4]), 2) == [0, 2]  # beyond it: the larger
    assert top_m(np.array([1.0, 0.0, 0.0]), 3) == [0, 1, 2]


@pytest.mark.parametrize("broken", ["_clarabel", "_polish"])
def test_either_stage_alone_still_finds_the_optimum(
    monkeypatch: pytest.MonkeyPatch, broken: str
) -> None:
    """Solver failure: the active-set polish from uniform weights; polish failure: the solver's."""
    import trainer.selection.objective as selection
    import trainer.selection.qp as qp

    monkeypatch.setattr(qp, broken, lambda *args, **kwargs: None)
    for seed in range(20):
        rng = np.random.default_rng(seed)
        n = int(rng.integers(2, 9))
        B = random_psd(rng, n, int(rng.integers(1, n + 2)))
        w = selection.solve_weights(B)
        if broken == "_clarabel":
            check_optimal(B, w)
        else:  # interior point alone: feasible, objective to the solver's tolerance
            assert w.min() >= 0 and abs(w.sum() - 1) < 1e-12 and np.isfinite(w).all()
            best = enumerate_qp(B)
            assert w @ B @ w <= best + 1e-7 * max(abs(best), np.abs(B).max())


@pytest.mark.parametrize("seed", range(24))
def test_linear_term_matches_enumeration(seed: int) -> None:
    """min wᵀPw + qᵀw on the simplex (qp-diverse's form): the optimum, for singular P too."""
    rng = np.random.default_rng(500 + seed)
    n = int(rng.integers(2, 8))
    P = random_psd(rng, n, int(rng.integers(1, n + 2)), scale=float(rng.choice([1e-3, 1.0, 50.0])))
    if seed % 3 == 0:
        P = P + np.eye(n)  # the ridge of qp-diverse
    q = rng.normal(size=n) * float(rng.choice([0.01, 1.0, 30.0]))
    w = solve_simplex_qp(P, q)
    assert w.min() >= 0.0 and abs(w.sum() - 1.0) <= 1e-12 and np.isfinite(w).all()
    best = enumerate_qp(P, q)
    got = float(w @ P @ w + q @ w)
    assert got <= best + 1e-9 * max(1.0, abs(best)), (got, best)


def test_linear_term_known_solutions() -> None:
    # P = I, q = -k: w is the Euclidean projection of k / 2 onto the simplex
    np.testing.assert_allclose(solve_simplex_qp(np.eye(3), -np.array([2.0, 1.0, 0.0])),
                               [0.75, 0.25, 0.0], atol=1e-12)  # fmt: skip
    np.testing.assert_allclose(solve_simplex_qp(np.zeros((3, 3)), np.array([1.0, -1.0, 0.0])),
                               [0.0, 1.0, 0.0], atol=1e-9)  # linear: the best vertex  # fmt: skip
    with pytest.raises(ValueError, match="linear term must have shape"):
        solve_simplex_qp(np.eye(2), np.zeros(3))
    with pytest.raises(ValueError, match="NaN or Inf"):
        solve_simplex_qp(np.eye(2), np.array([np.inf, 0.0]))
