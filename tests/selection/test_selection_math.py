"""Eq. 4, 9, 10 on hand examples; the selectors; select() end to end on synthetic snapshots."""

from __future__ import annotations

import json

import numpy as np
import pytest

from trainer.selection.indicator import DEFAULT_EPSILON, action_half_range
from trainer.selection.objective import (
    SELECTORS,
    b_matrix,
    b_vectors,
    error_indicator,
    matches_ensemble,
    select,
    solve_weights,
)
from trainer.types import ActionDistribution, SnapshotEvaluation


def test_indicator_discrete_with_median_threshold() -> None:
    errors = np.array([[0.1, -3.0, 0.5], [2.0, 0.2, -0.4]])
    actions = np.array([[0, 1, 1], [0, 0, 1]])
    a_e = np.array([0, 1, 0])
    L, t_err = error_indicator(errors, actions, a_e, discrete=True)
    assert t_err == pytest.approx(0.45)  # median of |L'| = (0.4 + 0.5) / 2
    # |L'| >= T_err: [[F, T, T], [T, F, F]]; match: [[T, T, F], [T, F, F]]
    np.testing.assert_array_equal(L, [[0, 1, 0], [1, 0, 0]])
    L, _ = error_indicator(errors, actions, a_e, discrete=True, t_err=0.0)
    np.testing.assert_array_equal(L, [[1, 1, 0], [1, 0, 0]])


def test_indicator_continuous_epsilon_is_absolute_on_actions_rescaled_per_dimension() -> None:
    """Eq. 4 as the paper: ||a_i - a_e|| < 0.01 on actions rescaled to [-1, 1] per dimension.

    Box [-2, 2] x [0, 10]: a difference of 0.015 env units in dimension 0 is 0.0075 rescaled
    (a match), 0.06 in dimension 1 is 0.012 rescaled (no match), though both are far inside
    0.01 x the box diagonal (0.108).
    """
    low, high = np.array([-2.0, 0.0]), np.array([2.0, 10.0])
    a_e = np.array([[0.0, 5.0], [1.0, 1.0], [-1.0, 9.0]])
    actions = np.repeat(a_e[None], 2, axis=0)  # (M=2, K=3, d=2)
    actions[0, 0] += [0.015, 0.0]  # rescaled 0.0075 -> match
    actions[0, 1] += [0.0, 0.06]  # rescaled 0.012 -> no match
    actions[0, 2] += [0.014, 0.035]  # rescaled hypot(0.007, 0.007) = 0.0099 -> match
    actions[1, 0] += [0.03, 0.0]  # rescaled 0.015 -> no match
    actions[1, 2] += [0.0, -0.049]  # rescaled 0.0098 -> match; actions[1, 1] is a_e itself
    kwargs = {"discrete": False, "low": low, "high": high}
    L, _ = error_indicator(np.ones((2, 3)), actions, a_e, t_err=0.0, **kwargs)
    np.testing.assert_array_equal(L, [[1, 0, 1], [0, 1, 1]])
    np.testing.assert_array_equal(
        matches_ensemble(actions, a_e, epsilon=DEFAULT_EPSILON, **kwargs), L.astype(bool)
    )
    # a wider radius admits the rest
    L, _ = error_indicator(np.ones((2, 3)), actions, a_e, t_err=0.0, epsilon=0.02, **kwargs)
    np.testing.assert_array_equal(L, np.ones((2, 3)))
    np.testing.assert_allclose(action_half_range(low, high, actions.reshape(-1, 2)), [2.0, 5.0])
    # a dimension without finite bounds is rescaled by the compared actions' spread
    spread = action_half_range(np.array([-np.inf, 0.0]), np.array([np.inf, 10.0]), a_e)
    np.testing.assert_allclose(spread, [1.0, 5.0])  # (1 - -1) / 2
    assert DEFAULT_EPSILON == 0.01


@pytest.mark.parametrize("epsilon", [0.0, -0.01, float("nan"), float("inf")])
def test_indicator_rejects_a_bad_epsilon(epsilon: float) -> None:
    with pytest.raises(ValueError, match="epsilon must be a finite distance > 0"):
        error_indicator(np.ones((1, 1)), np.zeros((1, 1, 1)), np.zeros((1, 1)), discrete=False,
                        low=-np.ones(1), high=np.ones(1), epsilon=epsilon)  # fmt: skip


def test_indicator_rejects_nan() -> None:
    with pytest.raises(ValueError, match="NaN"):
        error_indicator(np.array([[np.nan]]), np.zeros((1, 1)), np.zeros(1), discrete=True)


def test_b_and_B_hand_example() -> None:
    # M = 3 members, K = 2 states
    L = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    kl = np.zeros((3, 3, 2))
    kl[0, 1] = [0.2, 0.4]
    kl[0, 2] = [0.6, 0.0]
    kl[1, 0] = [0.1, 0.1]
    kl[2, 1] = [1.0, 2.0]
    kl[1, 1] = [9.0, 9.0]  # a diagonal entry must not count
    beta = 1.5
    b = b_vectors(L, kl, beta)
    # b_i = L_i - beta/(M-1) sum_{k != i} KL_ik
    expected = np.array(
        [
            [1.0 - 0.75 * 0.8, 0.0 - 0.75 * 0.4],
            [0.0 - 0.75 * 0.1, 1.0 - 0.75 * 0.1],
            [1.0 - 0.75 * 1.0, 1.0 - 0.75 * 2.0],
        ]
    )
    np.testing.assert_allclose(b, expected)
    B = b_matrix(b)
    np.testing.assert_allclose(B, expected @ expected.T / 2)
    assert np.linalg.eigvalsh(B).min() >= -1e-12
    np.testing.assert_allclose(b_vectors(L[:1], kl[:1, :1], beta), L[:1])  # M = 1: no KL term


def synthetic(
    n_members: int, n_states: int, *, discrete: bool, seed: int = 0
) -> list[SnapshotEvaluation]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_members):
        if discrete:
            logits = rng.normal(size=(n_states, 3))
            dist = ActionDistribution("categorical", logits=logits)
            actions = logits.argmax(axis=1)
        else:
            mean = rng.normal(size=(n_states, 2)) * 0.1
            dist = ActionDistribution("gaussian", mean=mean, log_std=np.full((n_states, 2), -1.0))
            actions = np.clip(mean, -1, 1)
        out.append(SnapshotEvaluation(actions, dist, rng.normal(size=n_states)))
    return out


@pytest.mark.parametrize("discrete", [True, False])
@pytest.mark.parametrize("selector", sorted(SELECTORS))
def test_select_every_selector(discrete: bool, selector: str) -> None:
    evaluations = synthetic(5, 40, discrete=discrete)
    returns = [1.0, 5.0, 3.0, None, 4.0]
    measured = [2.0, None, 7.0, 7.0, 1.0]  # a tie at 7: the later snapshot ranks first
    bounds = {} if discrete else {"low": -np.ones(2), "high": np.ones(2)}
    result = select(
        evaluations, returns=returns, measured=measured, m=3, selector=selector,
        discrete=discrete, **bounds,
    )  # fmt: skip
    expected = {
        "eval-return": [0, 2, 3],  # unmeasured snapshot 1 ranks last
        "top-return": [1, 2, 4],
        "last-m": [2, 3, 4],
        "all": [0, 1, 2, 3, 4],
    }
    if selector in expected:
        assert result.chosen == expected[selector]
    assert len(result.chosen) == (5 if selector == "all" else 3)
    assert result.w.sum() == pytest.approx(1.0) and result.w.min() >= 0
    np.testing.assert_allclose(result.w, solve_weights(result.B))
    assert result.weights.sum() == pytest.approx(1.0)
    data = json.loads(json.dumps(result.to_json(), allow_nan=False))
    assert data["chosen"] == result.chosen
    assert np.array(data["B"]).shape == (5, 5) and np.array(data["kl_mean"]).shape == (5, 5)
    assert data["returns"][3] is None and data["measured_returns"][1] is None
    assert len(data["error_rate"]) == 5 and data["t_err"] >= 0
    assert data["strategy"] == ("majority_vote" if discrete else "average")


def test_qp_selector_takes_top_weights_and_random_is_seeded() -> None:
    evaluations = synthetic(6, 50, discrete=True, seed=3)
    returns = [0.0] * 6
    qp = select(evaluations, returns=returns, m=2, discrete=True)
    order = np.argsort(-qp.w, kind="stable")
    assert set(qp.chosen) <= set(order[: 2 + int((qp.w == qp.w[order[1]]).sum())])
    np.testing.assert_allclose(qp.weights, qp.w)
    a = select(evaluations, returns=returns, m=3, selector="random", discrete=True, seed=5)
    b = select(evaluations, returns=returns, m=3, selector="random", discrete=True, seed=5)
    assert a.chosen == b.chosen
    draws = {
        tuple(
            select(
                evaluations, returns=returns, m=3, selector="random", discrete=True, seed=s
            ).chosen
        )
        for s in range(8)
    }
    assert len(draws) > 1


def test_identical_snapshots_tie_to_later() -> None:
    one = synthetic(1, 30, discrete=True)[0]
    result = select([one] * 4, returns=[0.0] * 4, m=2, discrete=True)
    np.testing.assert_allclose(result.w, 0.25, atol=1e-9)
    assert result.chosen == [2, 3]
    np.testing.assert_array_equal(result.kl_mean, 0.0)


def test_erring_member_is_dropped() -> None:
    """Same distributions (KL = 0): b_i = L_i, and the member whose errors count gets w = 0."""
    n_states = 20
    logits = np.tile([1.0, 0.0, -1.0], (n_states, 1))
    errors = [np.full(n_states, 10.0), *[np.full(n_states, 0.1)] * 3]
    evaluations = [
        SnapshotEvaluation(
            np.zeros(n_states, int), ActionDistribution("categorical", logits=logits), e
        )
        for e in errors
    ]
    result = select(evaluations, returns=[0.0] * 4, m=2, discrete=True, t_err=1.0)
    np.testing.assert_array_equal(result.error_rate, [1.0, 0.0, 0.0, 0.0])
    assert result.w[0] == 0.0
    assert result.chosen == [2, 3]  # the error-free members tie; ties go to the later snapshots


def test_errors_and_diversity_balance() -> None:
    """Eq. 2 drives sum_i w_i b_i(s) to 0: a member whose KL offsets another's errors is paired."""
    L = np.array([[1.0, 1.0], [0.0, 0.0], [0.0, 0.0]])
    kl = np.zeros((3, 3, 2))
    kl[2, 0] = kl[2, 1] = [2.0, 2.0]  # b_2 = -1/2 * 4 = -2 with beta = 1, M = 3
    kl[1, 0] = [0.2, 0.2]  # b_1 = -0.1
    B = b_matrix(b_vectors(L, kl, 1.0))
    w = solve_weights(B)
    assert w @ B @ w == pytest.approx(0.0, abs=1e-12)
    assert w[0] > 0 and w[1] + w[2] > 0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"m": 0}, r"members m must be in \[1, M=3\]"),
        ({"m": 4}, r"members m must be in \[1, M=3\]"),
        ({"m": 2, "beta": -0.1}, r"beta must be in \[0, 10\]"),
        ({"m": 2, "beta": 10.5}, r"beta must be in \[0, 10\]"),
        ({"m": 2, "selector": "best"}, "unknown selector 'best'"),
    ],
)
def test_select_rejects_bad_settings(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        select(synthetic(3, 5, discrete=True), returns=[0.0] * 3, discrete=True, **kwargs)


def test_select_rejects_a_strategy_of_the_other_kind() -> None:
    with pytest.raises(ValueError):
        select(synthetic(3, 5, discrete=True), returns=[0.0] * 3, m=2, discrete=True,
               strategy="average")  # fmt: skip


def test_eval_return_needs_measured_returns_and_ties_go_to_the_later() -> None:
    evaluations = synthetic(4, 30, discrete=True)
    with pytest.raises(ValueError, match="needs the snapshots' measured returns"):
        select(evaluations, returns=[None] * 4, m=2, selector="eval-return", discrete=True)
    result = select(
        evaluations, returns=[None] * 4, measured=[5.0, 5.0, 5.0, 1.0], m=2,
        selector="eval-return", discrete=True,
    )  # fmt: skip
    assert result.chosen == [1, 2]
    # eval-return keeps the QP's weights (weighted_average uses them); the QP is solved anyway
    np.testing.assert_allclose(result.weights, result.w)
