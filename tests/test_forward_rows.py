"""A request costs what it asks: an answer from k of the n loaded members runs the stack of those
k alone (``ServedEnsemble.stack``), and the decision plays each candidate through the stack of
its own members, the one the server answers it with."""

from __future__ import annotations

import numpy as np
import pytest

from seerl.embedded import embedded_bundle
from seerl.served import ServedEnsemble
from seerl.spaces import sample_observations


@pytest.fixture(scope="module", params=["pendulum-sac", "hopper-sac"])
def served(request) -> ServedEnsemble:
    return ServedEnsemble.load(embedded_bundle(request.param), members="all")


def test_an_answer_from_k_members_runs_their_stack_alone(served):
    obs = sample_observations(served.observation_space, 16, np.random.default_rng(5))
    full = served.forward(obs)  # every loaded member
    for rows in ([1], [2, 0]):
        assert served.stack(rows).m == len(rows)  # k members, not n
        part = served.forward(obs, rows)
        assert part.action.shape[0] == len(rows)
        np.testing.assert_allclose(part.action, full.action[rows], rtol=0, atol=1e-6)
        answer = served.act_batch(obs, strategy="average", members=[served.member_indices[r]
                                                                      for r in rows])  # fmt: skip
        mean = np.clip(part.action.mean(axis=0), served.low, served.high)
        np.testing.assert_allclose(answer.actions, mean, rtol=0, atol=1e-6)
    every = list(range(len(served.member_indices)))
    assert served.stack(None) is served.ensemble and served.stack(every) is served.ensemble
    with pytest.raises(ValueError, match="combine takes the forward of exactly those rows"):
        served.combine(full, served.resolve("average", [served.member_indices[1]]))


def test_a_candidate_scores_the_same_whatever_is_played_beside_it():
    """One snapshot alone, and the same snapshot among the decision's candidates: each member
    set runs its own stack, so the others' episodes never change its bits (continuous actions,
    where a last bit changes the episode)."""
    from seerl.episodes import Candidate, play
    from trainer.selection.decision import candidates_for

    served = ServedEnsemble.load(embedded_bundle("pendulum-sac"), members="all")
    everyone = candidates_for(served, list(served.ensemble_members))
    alone = [c for c in everyone if c.members == (3,)]
    assert len(everyone) > 5 and len(alone) == 1
    seeds = [7, 8, 9]
    together = {r.candidate.name: r.returns for r in play(served, served.bundle.manifest["env"],
                                                            everyone, seeds)}  # fmt: skip
    (single,) = play(served, served.bundle.manifest["env"], alone, seeds)
    assert single.returns == together[alone[0].name]
    assert isinstance(alone[0], Candidate)
