"""The stacked (fused) forward equals running the members one by one, for every head type."""

import pytest
import torch

from seerl.ensemble import ObsNormalization, StackedEnsemble
from seerl.policies import PolicySpec, build_member
from tests.factories import HEAD_CASES, random_members, random_observations


@pytest.mark.parametrize("case", sorted(HEAD_CASES))
@pytest.mark.parametrize("m", [1, 3, 5])
def test_stacked_forward_matches_members(case, m):
    spec, obs_space, action_space = HEAD_CASES[case]
    members = random_members(case, m, seed=m)
    ensemble = StackedEnsemble(spec, obs_space, action_space, members)
    obs = random_observations(case, 7, seed=m)
    with torch.inference_mode():
        fused = ensemble(obs)
        for k, tensors in enumerate(members):
            single = build_member(spec, obs_space, action_space, tensors)(obs)
            if action_space.type == "discrete":
                assert torch.equal(fused.action[k], single.action)
            else:
                torch.testing.assert_close(fused.action[k], single.action, atol=1e-5, rtol=1e-5)
            for field in ("logits", "mean", "log_std"):
                a, b = getattr(fused, field), getattr(single, field)
                assert (a is None) == (b is None)
                if a is not None:
                    torch.testing.assert_close(a[k], b, atol=1e-5, rtol=1e-5)
    assert fused.action.shape[:2] == (m, 7)


def test_members_differ_so_the_check_means_something():
    spec, obs_space, action_space = HEAD_CASES["squashed_gaussian"]
    ensemble = StackedEnsemble(
        spec, obs_space, action_space, random_members("squashed_gaussian", 3)
    )
    out = ensemble(random_observations("squashed_gaussian", 16))
    assert not torch.allclose(out.action[0], out.action[1])


def test_normalization_is_per_member():
    case = "gaussian"
    spec, obs_space, action_space = HEAD_CASES[case]
    members = random_members(case, 2)
    mean = torch.stack([torch.zeros(5), torch.ones(5)])
    var = torch.stack([torch.ones(5), torch.full((5,), 4.0)])
    norm = ObsNormalization(mean, var, clip=10.0, epsilon=0.0)
    ensemble = StackedEnsemble(spec, obs_space, action_space, members, norm)
    obs = random_observations(case, 4)
    out = ensemble(obs)
    for k in range(2):
        z = ((obs - mean[k]) / var[k].sqrt()).clamp(-10, 10)
        ref = build_member(spec, obs_space, action_space, members[k])(z)
        torch.testing.assert_close(out.action[k], ref.action)


def test_continuous_actions_respect_bounds():
    for case in ("gaussian", "squashed_gaussian", "deterministic"):
        spec, obs_space, action_space = HEAD_CASES[case]
        ens = StackedEnsemble(spec, obs_space, action_space, random_members(case, 3))
        act = ens(random_observations(case, 64) * 100).action
        low = torch.as_tensor(action_space.low, dtype=torch.float32)
        high = torch.as_tensor(action_space.high, dtype=torch.float32)
        assert torch.all(act >= low - 1e-6) and torch.all(act <= high + 1e-6)


def test_wrong_weights_are_refused():
    spec, obs_space, action_space = HEAD_CASES["categorical"]
    members = random_members("categorical", 2)
    del members[1]["trunk.0.bias"]
    with pytest.raises(ValueError, match=r"missing \['trunk.0.bias'\]"):
        StackedEnsemble(spec, obs_space, action_space, members)
    members = random_members("categorical", 1)
    members[0]["trunk.0.weight"] = torch.zeros(3, 3)
    with pytest.raises(ValueError, match="shape"):
        StackedEnsemble(spec, obs_space, action_space, members)


def test_head_must_fit_action_space():
    spec, obs_space, _ = HEAD_CASES["categorical"]
    _, _, box = HEAD_CASES["gaussian"]
    with pytest.raises(ValueError, match="does not fit a box action space"):
        StackedEnsemble(
            PolicySpec.from_json(spec), obs_space, box, random_members("categorical", 1)
        )
