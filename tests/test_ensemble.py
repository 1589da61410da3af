"""The stacked (fused) forward equals running the members one by one, for every head type."""

import pytest
import torch

from seerl.ensemble import ObsNormalization, StackedEnsemble
from seerl.policies import MemberPolicy, PolicySpec, build_member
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


# --- mixed ensembles (bundle format 2): one fused group per architecture ----------------------

OBS4 = HEAD_CASES["categorical"][1]
MIXED_SPECS = {
    "tanh16": {
        "trunk": {"hidden": [16, 16], "activation": "tanh"},
        "head": {"type": "categorical"},
    },
    "relu8": {"trunk": {"hidden": [8], "activation": "relu"}, "head": {"type": "categorical"}},
    "q2": {
        "trunk": {"hidden": [8], "activation": "relu"},
        "head": {"type": "qvalues", "quantiles": 2},
    },
}


def _mixed_members(names, action_space, seed=0):
    """Random weights of one member per name of MIXED_SPECS."""
    members = []
    for k, name in enumerate(names):
        torch.manual_seed(seed * 100 + k)
        policy = MemberPolicy(PolicySpec.from_json(MIXED_SPECS[name]), OBS4, action_space)
        members.append({n: t.clone() for n, t in policy.state_dict().items()})
    return members


def test_mixed_members_run_in_one_group_per_architecture():
    action_space = HEAD_CASES["categorical"][2]
    names = ["tanh16", "relu8", "tanh16", "q2", "relu8"]
    members = _mixed_members(names, action_space)
    specs = [MIXED_SPECS[n] for n in names]
    ensemble = StackedEnsemble(specs, OBS4, action_space, members)
    assert ensemble.group_members == ((0, 2), (1, 4), (3,))
    assert ensemble.heads == ("categorical", "categorical", "categorical", "qvalues", "categorical")
    # Each group is one stack: its layers hold the weights of exactly its members.
    assert [g.trunk[0][0].shape[0] for _, g in ensemble.groups] == [2, 2, 1]
    obs = random_observations("categorical", 9, seed=4)
    with torch.inference_mode():
        fused = ensemble(obs)
        for k, (spec, tensors) in enumerate(zip(specs, members, strict=True)):
            single = build_member(spec, OBS4, action_space, tensors)(obs)
            assert torch.equal(fused.action[k], single.action), f"member {k}"
            torch.testing.assert_close(fused.logits[k], single.logits, atol=1e-5, rtol=1e-5)
    assert fused.mean is None and fused.action.shape == (5, 9)


def test_one_spec_for_all_is_one_group():
    spec, obs_space, action_space = HEAD_CASES["squashed_gaussian"]
    ensemble = StackedEnsemble(
        [spec] * 3, obs_space, action_space, random_members("squashed_gaussian", 3)
    )
    assert ensemble.group_members == ((0, 1, 2),)


def test_mixed_normalization_applies_to_the_members_that_use_it():
    action_space = HEAD_CASES["categorical"][2]
    names = ["tanh16", "tanh16", "relu8"]
    members = _mixed_members(names, action_space, seed=1)
    specs = [MIXED_SPECS[n] for n in names]
    mean = torch.stack([torch.ones(4), torch.zeros(4), torch.full((4,), -1.0)])
    var = torch.stack([torch.full((4,), 4.0), torch.ones(4), torch.full((4,), 9.0)])
    norm = ObsNormalization(mean, var, clip=10.0, epsilon=0.0, active=(True, False, True))
    ensemble = StackedEnsemble(specs, OBS4, action_space, members, norm)
    # Same spec, one normalised and one not: two groups.
    assert ensemble.group_members == ((0,), (1,), (2,))
    obs = random_observations("categorical", 6, seed=2) * 3
    out = ensemble(obs)
    for k in range(3):
        z = ((obs - mean[k]) / var[k].sqrt()).clamp(-10, 10) if norm.applies_to(k) else obs
        ref = build_member(specs[k], OBS4, action_space, members[k])(z)
        torch.testing.assert_close(out.logits[k], ref.logits)


def test_a_head_that_misfits_the_space_is_refused_in_a_mix():
    action_space = HEAD_CASES["categorical"][2]
    spec = HEAD_CASES["gaussian"][0]
    good = _mixed_members(["tanh16"], action_space)
    with pytest.raises(ValueError, match="does not fit a discrete action space"):
        StackedEnsemble([MIXED_SPECS["tanh16"], {**spec}], OBS4, action_space, good * 2)
    with pytest.raises(ValueError, match="2 policy specs for 1 members"):
        StackedEnsemble([MIXED_SPECS["tanh16"]] * 2, OBS4, action_space, good)


# --- the stack undone: each member's weights back out, and a stack of some members -------------


@pytest.mark.parametrize("case", sorted(HEAD_CASES))
def test_member_weights_are_the_tensors_that_were_stacked(case):
    spec, obs_space, action_space = HEAD_CASES[case]
    members = random_members(case, 3, seed=4)
    ensemble = StackedEnsemble(spec, obs_space, action_space, members)
    back = ensemble.member_weights()
    assert len(back) == 3
    for original, recovered in zip(members, back, strict=True):
        assert set(recovered) == set(original)
        for name, tensor in original.items():
            assert torch.equal(recovered[name], tensor), name


def test_a_subset_answers_as_those_rows_of_the_whole_stack():
    from tests.test_bundle import MIX_ACTIONS, MIX_OBS, MIX_SPECS

    names = ["a2c", "dqn", "acer", "a2c", "dqn"]
    specs = [MIX_SPECS[n] for n in names]
    torch.manual_seed(0)
    members = [
        dict(MemberPolicy(PolicySpec.from_json(s), MIX_OBS, MIX_ACTIONS).state_dict())
        for s in specs
    ]
    norm = ObsNormalization(
        torch.randn(5, 4), torch.rand(5, 4) + 0.5, active=(True, False, True, True, True)
    )
    ensemble = StackedEnsemble(specs, MIX_OBS, MIX_ACTIONS, members, norm)
    obs = torch.randn(9, 4)
    subset = ensemble.subset([4, 0, 1])
    assert subset.m == 3 and subset.heads == ("qvalues", "categorical", "qvalues")
    with torch.inference_mode():
        whole, part = ensemble(obs), subset(obs)
    assert torch.equal(part.action, whole.action[[4, 0, 1]])
    torch.testing.assert_close(part.logits, whole.logits[[4, 0, 1]])
    with pytest.raises(ValueError, match="at least one member"):
        ensemble.subset([])
