"""Reservoir sampling (Algorithm R, then L): capacity, uniformity, resume, deferred copies."""

from __future__ import annotations

import numpy as np

from trainer.reservoir import Reservoir


def _offer(res: Reservoir, start: int, stop: int, n_envs: int = 2) -> None:
    for s in range(start, stop, n_envs):
        ids = np.arange(s, s + n_envs)
        res.add(ids[:, None].astype(np.float32), ids, ids, ids[:, None] + 0.5, ids % 2)


def test_keeps_first_k_then_stays_at_capacity():
    res = Reservoir(10, seed=0)
    _offer(res, 0, 6)
    assert len(res) == 6
    assert sorted(res.transitions().obs[:, 0]) == [0, 1, 2, 3, 4, 5]
    _offer(res, 6, 1000)
    tr = res.transitions()
    assert len(tr.obs) == 10 and res.seen == 1000
    np.testing.assert_allclose(tr.next_obs[:, 0], tr.obs[:, 0] + 0.5)  # rows stay aligned
    np.testing.assert_array_equal(tr.actions, tr.obs[:, 0].astype(int))


def test_sample_is_uniform_over_the_stream():
    # Each of 100 items should be kept with probability K/n = 0.2.
    hits = np.zeros(100)
    for seed in range(300):
        res = Reservoir(20, seed=seed)
        _offer(res, 0, 100, n_envs=4)
        hits[res.transitions().obs[:, 0].astype(int)] += 1
    freq = hits / 300
    assert abs(freq[:50].mean() - freq[50:].mean()) < 0.03
    assert np.all(np.abs(freq - 0.2) < 0.1)


def test_save_load_continues_identically(tmp_path):
    a = Reservoir(8, seed=3)
    _offer(a, 0, 40)
    a.save(tmp_path / "r.npz")
    b = Reservoir.load(tmp_path / "r.npz")
    _offer(a, 40, 200)
    _offer(b, 40, 200)
    np.testing.assert_array_equal(a.transitions().obs, b.transitions().obs)
    assert a.seen == b.seen == 200


def test_uniform_when_the_sample_fills_mid_step():
    # K = 7 fills inside a 4-env step; items must still be kept with probability K / n.
    hits = np.zeros(120)
    for seed in range(400):
        res = Reservoir(7, seed=seed)
        _offer(res, 0, 120, n_envs=4)
        kept = res.transitions().obs[:, 0].astype(int)
        assert len(set(kept)) == 7  # no item twice
        hits[kept] += 1
    freq = hits / 400
    assert abs(freq.mean() - 7 / 120) < 1e-12
    assert abs(freq[:60].mean() - freq[60:].mean()) < 0.015
    assert np.all(np.abs(freq - 7 / 120) < 0.05)


def test_arrays_changed_after_the_step_do_not_change_the_sample():
    # SB3's on-policy learners add the bootstrapped value to a truncated step's reward in place,
    # after the recorder offered it; the sample must keep what the env returned.
    res = Reservoir(4, seed=0)
    obs, actions = np.zeros((2, 3), np.float32), np.array([1, 2])
    rewards, dones = np.array([1.0, 2.0], np.float32), np.array([0.0, 1.0], np.float32)
    res.add(obs, actions, rewards, obs + 1, dones)
    obs += 7
    actions[:] = 9
    rewards += 100
    dones[:] = 5
    tr = res.transitions()
    np.testing.assert_array_equal(tr.rewards, [1.0, 2.0])
    np.testing.assert_array_equal(tr.actions, [1, 2])
    np.testing.assert_array_equal(tr.obs, np.zeros((2, 3)))
    np.testing.assert_array_equal(tr.next_obs, np.ones((2, 3)))
    np.testing.assert_array_equal(tr.dones, [0.0, 1.0])


def test_deferred_copies_equal_immediate_ones(monkeypatch):
    # The same stream sampled with copies deferred over 64 steps and with a copy every step.
    import trainer.reservoir as module

    samples = []
    for pending in (64, 1):
        monkeypatch.setattr(module, "PENDING_STEPS", pending)
        res = Reservoir(50, seed=11)
        _offer(res, 0, 5_000, n_envs=8)
        samples.append(res.transitions())
    for a, b in zip(*samples, strict=True):
        np.testing.assert_array_equal(a, b)
