"""seerl.combine's checked fast path gives exactly what the fully checked public API gives."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from seerl.combine import MemberOutputs, combine, sample_members, softmax
from seerl.policies import DISCRETE_HEADS
from seerl.strategies import (
    STRATEGIES,
    Strategy,
    aggregate_batch,
    agreement_batch,
    strategies_for,
)

M, N = 5, 7


def discrete_outputs(rng: np.random.Generator, n_actions: int = 3) -> MemberOutputs:
    logits = rng.standard_normal((M, N, n_actions)).astype(np.float32)
    # few actions and rounded logits: ties in the votes happen, so the tie break is compared too
    logits = np.round(logits, 0)
    return MemberOutputs(logits.argmax(-1).astype(np.int64), logits, None, None)


def continuous_outputs(rng: np.random.Generator, shape: tuple[int, ...]) -> MemberOutputs:
    mean = rng.standard_normal((M, N, int(np.prod(shape)))).astype(np.float32)
    log_std = rng.uniform(-2, 0, mean.shape).astype(np.float32)
    action = np.clip(mean, -1.0, 1.0).reshape(M, N, *shape)
    return MemberOutputs(action, None, mean, log_std)


PARAMS = {"binning": [None, {"bins": 3}], "density": [None, {"h": 0.5}]}


def resolved(name: str, params: dict[str, Any] | None = None) -> dict[str, Any]:
    """combine's strategy and params as ``ServedEnsemble.resolve`` hands them over: the
    registered record and the params it checked."""
    record = STRATEGIES[name]
    return {"strategy": record, "params": record.resolve_params(params)}


@pytest.mark.parametrize("deterministic", [True, False])
@pytest.mark.parametrize("seed", [None, 3])
@pytest.mark.parametrize("strategy", strategies_for("discrete"))
def test_discrete_matches_public_api(strategy: str, seed: int | None, deterministic: bool) -> None:
    rng = np.random.default_rng(0)
    out = discrete_outputs(rng)
    rows = np.array([4, 0, 2, 1])
    weights = rng.uniform(0.1, 1.0, len(rows))
    got = combine(
        out,
        kind="discrete",
        head="categorical",
        action_shape=(),
        rows=rows,
        **resolved(strategy),
        weights=weights,
        deterministic=deterministic,
        seed=seed,
    )
    if deterministic:
        members, tie_seed = out.action[rows], seed
        np.testing.assert_array_equal(got.member_actions, members)
    else:
        members, tie_seed = got.member_actions, seed
        if seed is not None:  # the same seed draws the same member samples
            again = sample_members(
                out,
                head="categorical",
                low=None,
                high=None,
                action_shape=(),
                rng=np.random.default_rng([seed, 1]),
            )
            np.testing.assert_array_equal(members, again[rows])
    probs = softmax(out.logits[rows]) if STRATEGIES[strategy].needs_probs else None
    if tie_seed is not None:
        want = aggregate_batch(strategy, members, probs=probs, weights=weights, seed=tie_seed)
        np.testing.assert_array_equal(got.actions, want)
    elif deterministic:  # no seed: a tie goes to the smallest tied action, as in the graph
        np.testing.assert_array_equal(got.actions, _smallest_tied(strategy, members, probs))
    assert got.actions.dtype == np.int64 and got.actions.shape == (N,)
    np.testing.assert_array_equal(got.agreement, agreement_batch("discrete", members, got.actions))


def _smallest_tied(strategy: str, members: np.ndarray, probs: np.ndarray | None) -> np.ndarray:
    """The vote by hand, each tie to its smallest action (members (m, N), probs (m, N, n))."""
    if strategy == "soft_vote":
        assert probs is not None
        mean = probs.mean(axis=0)  # (N, n)
        tied = np.isclose(mean, mean.max(axis=-1, keepdims=True), rtol=1e-9, atol=0.0)
        return np.argmax(tied, axis=-1)
    n = int(members.max()) + 1
    votes = np.stack([(members == a).sum(axis=0) for a in range(n)])  # (n, N)
    return np.argmax(votes == votes.max(axis=0), axis=0)  # the first (smallest) tied action


@pytest.mark.parametrize("head", DISCRETE_HEADS)
def test_sampling_draws_from_every_discrete_head(head: str) -> None:
    # Q-learners' logits are their Q-values: sampling is a softmax over them, as for categorical.
    out = discrete_outputs(np.random.default_rng(0), n_actions=4)
    sampled = sample_members(
        out, head=head, low=None, high=None, action_shape=(), rng=np.random.default_rng(1)
    )
    assert sampled.shape == (M, N) and sampled.dtype == np.int64
    assert ((sampled >= 0) & (sampled < 4)).all()
    again = sample_members(
        out, head="categorical", low=None, high=None, action_shape=(), rng=np.random.default_rng(1)
    )
    np.testing.assert_array_equal(sampled, again)


@pytest.mark.parametrize("shape", [(1,), (3,), (2, 2)])
@pytest.mark.parametrize("strategy", strategies_for("continuous"))
def test_continuous_matches_public_api(strategy: str, shape: tuple[int, ...]) -> None:
    rng = np.random.default_rng(1)
    out = continuous_outputs(rng, shape)
    low, high = np.full(shape, -0.8, np.float32), np.full(shape, 0.9, np.float32)
    rows = np.array([3, 1, 0])
    weights = rng.uniform(0.1, 1.0, len(rows))
    for params in PARAMS.get(strategy, [None]):
        got = combine(
            out,
            kind="continuous",
            head="gaussian",
            action_shape=shape,
            rows=rows,
            **resolved(strategy, params),
            weights=weights,
            low=low,
            high=high,
        )
        members = out.action[rows]
        want = aggregate_batch(
            strategy, members, low=low, high=high, weights=weights, params=params
        )
        np.testing.assert_array_equal(got.actions, want)
        assert got.actions.dtype == want.dtype == np.float32
        want_agreement = agreement_batch("continuous", members, want, low=low, high=high)
        np.testing.assert_array_equal(got.agreement, want_agreement)


def test_unbounded_dimensions_match_public_api() -> None:
    out = continuous_outputs(np.random.default_rng(2), (2,))
    low, high = np.array([-np.inf, -1.0]), np.array([np.inf, 1.0])
    got = combine(
        out,
        kind="continuous",
        head="gaussian",
        action_shape=(2,),
        rows=np.arange(M),
        **resolved("average"),
        weights=np.full(M, 0.2),
        low=low,
        high=high,
    )
    members = out.action
    np.testing.assert_array_equal(
        got.actions, aggregate_batch("average", members, low=low, high=high)
    )
    np.testing.assert_array_equal(
        got.agreement, agreement_batch("continuous", members, got.actions, low=low, high=high)
    )


def test_what_can_vary_is_still_checked() -> None:
    out = continuous_outputs(np.random.default_rng(3), (1,))
    common = dict(
        kind="continuous", head="gaussian", action_shape=(1,), rows=np.arange(M), low=-np.ones(1),
        high=np.ones(1),
    )  # fmt: skip
    bad = MemberOutputs(out.action.copy(), None, out.mean, out.log_std)
    bad.action[2, 0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        combine(bad, **resolved("average"), weights=None, **common)


def test_combine_runs_the_record_it_is_given_without_a_lookup() -> None:
    """The record and params come resolved (ServedEnsemble.resolve): combine neither looks the
    name up in STRATEGIES nor checks the params again."""
    out = continuous_outputs(np.random.default_rng(4), (2,))
    seen: list[dict[str, Any]] = []

    def first_member(actions: np.ndarray, ctx: Any) -> np.ndarray:
        seen.append(dict(ctx.params))
        return actions[0]

    unregistered = Strategy("first_member", "continuous", {}, "member 0's action", first_member)
    assert unregistered.name not in STRATEGIES
    got = combine(
        out, kind="continuous", head="gaussian", action_shape=(2,), rows=np.array([2, 0]),
        strategy=unregistered, params={"as": "given"}, weights=None, low=-np.ones(2),
        high=np.ones(2),
    )  # fmt: skip
    np.testing.assert_array_equal(got.actions, out.action[2])
    assert seen == [{"as": "given"}]


def test_row_seeds_break_each_rows_ties_as_that_row_alone() -> None:
    """One combine over N episodes with one seed per row = N one-row calls with those seeds."""
    from seerl.combine import MemberOutputs, combine

    rng = np.random.default_rng(0)
    m, n, n_actions = 4, 200, 3
    logits = rng.integers(0, 2, size=(m, n, n_actions)).astype(np.float32)  # many exact ties
    actions = logits.argmax(-1).astype(np.int64)
    out = MemberOutputs(action=actions, logits=logits, mean=None, log_std=None)
    seeds = [int(s) for s in rng.integers(0, 2**31, size=n)]
    rows = np.arange(m)
    for strategy in ("majority_vote", "soft_vote"):
        batched = combine(
            out, kind="discrete", head="categorical", action_shape=(), rows=rows,
            **resolved(strategy), weights=np.ones(m), row_seeds=seeds,
        )  # fmt: skip
        for i in range(n):
            one = MemberOutputs(action=actions[:, i : i + 1], logits=logits[:, i : i + 1],
                                mean=None, log_std=None)  # fmt: skip
            alone = combine(
                one, kind="discrete", head="categorical", action_shape=(), rows=rows,
                **resolved(strategy), weights=np.ones(m), seed=seeds[i],
            )  # fmt: skip
            assert batched.actions[i] == alone.actions[0], (strategy, i)
        # the ties are real: without per-row seeds one seed decides them all differently
        shared = combine(
            out, kind="discrete", head="categorical", action_shape=(), rows=rows,
            **resolved(strategy), weights=np.ones(m), seed=seeds[0],
        )  # fmt: skip
        assert (shared.actions != batched.actions).any()
