"""Baseline B1's member seeds: spawned from the run seed, so two run seeds never share a member."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from tests.trainer.helpers import tiny_config
from trainer.seeds import SEED_MASK, member_seed, member_seeds, perturbation_seed
from trainer.snapshots.store import list_snapshots, load_snapshot_model
from trainer.training.train import train


@pytest.mark.parametrize("run_seed", [0, 1, 12345])
@pytest.mark.parametrize("members", [1, 5, 9])
def test_member_seed_is_the_spawned_child(run_seed, members):
    children = np.random.SeedSequence(run_seed).spawn(members)
    want = [int(c.generate_state(1)[0]) & SEED_MASK for c in children]
    assert member_seeds(run_seed, members) == want
    # A pure function of (run seed, k): member k's seed does not depend on M (resume needs it).
    assert member_seeds(run_seed, 9)[:members] == want


def test_no_two_run_seeds_share_a_member():
    sets = {s: set(member_seeds(s, 5)) for s in range(20)}
    assert all(len(v) == 5 for v in sets.values())
    for a, b in itertools.combinations(sets, 2):
        assert not sets[a] & sets[b], (a, b)
    # B3's noise seeds are on another branch: no member of the same run seed uses them.
    assert not {perturbation_seed(0, i) for i in range(1, 6)} & sets[0]


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: member_seed(-1, 1), "non-negative"),
        (lambda: member_seed(1.5, 1), "non-negative"),
        (lambda: member_seed(0, 0), "numbered from 1"),
        (lambda: perturbation_seed(0, 0), "numbered from 1"),
    ],
)
def test_bad_seeds_are_refused(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_b1_runs_with_seeds_0_and_1_share_no_member(tmp_path):
    """Real CartPole runs: each member's recorded seed is its spawned seed, and no member of the
    seed-0 run equals one of the seed-1 run (with ``seed + k - 1`` member 2 of run 0 and member 1
    of run 1 were the same learner, bit for bit)."""
    members: dict[tuple[int, int], dict[str, torch.Tensor]] = {}
    for seed in (0, 1):
        config = tiny_config("a2c", 96, 3, baseline="independent", seed=seed)
        run_dir = tmp_path / f"seed{seed}"
        train(config, run_dir)
        records = list_snapshots(run_dir)
        assert [r["seed"] for r in records] == member_seeds(seed, 3)
        assert [r["step"] for r in records] == [32, 64, 96]
        for r in records:
            model, _ = load_snapshot_model(run_dir, r["cycle"])
            members[seed, r["cycle"]] = model.policy.state_dict()
    for a, b in itertools.combinations(members, 2):
        same = [torch.equal(members[a][k], members[b][k]) for k in members[a]]
        assert not any(same), f"members {a} and {b} share parameters"
    assert not set(member_seeds(0, 3)) & set(member_seeds(1, 3))
