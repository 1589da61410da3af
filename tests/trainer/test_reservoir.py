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
        monkeypatch.setattr(module, "STAGE_STEPS", pending)
        res = Reservoir(50, seed=11)
        _offer(res, 0, 5_000, n_envs=8)
        samples.append(res.transitions())
    for a, b in zip(*samples, strict=True):
        np.testing.assert_array_equal(a, b)


def test_uniform_over_a_long_stream_in_the_replacement_phase():
    # K = 40 of 4,000 items (8 per step): nearly all of the stream is seen after the sample filled,
    # so this checks the drawn-ahead replacement schedule, not the fill.
    hits = np.zeros(4_000)
    seeds = 150
    for seed in range(seeds):
        res = Reservoir(40, seed=seed)
        _offer(res, 0, 4_000, n_envs=8)
        kept = res.transitions().obs[:, 0].astype(int)
        assert len(set(kept)) == 40
        hits[kept] += 1
    freq = hits.reshape(10, 400).mean(axis=1) / seeds  # ten stretches of the stream
    np.testing.assert_allclose(freq, 40 / 4_000, rtol=0.12)


def test_saved_mid_run_with_rows_staged_continues_identically(tmp_path, monkeypatch):
    # Saving flushes the staged rows and keeps the replacements drawn ahead, so a resumed run
    # samples as the uninterrupted one whatever was staged at the time.
    import trainer.reservoir as module

    monkeypatch.setattr(module, "STAGE_STEPS", 1_000)  # nothing moves into the sample before save
    a = Reservoir(30, seed=5)
    _offer(a, 0, 1_000, n_envs=4)
    assert a._stage_starts  # rows are staged
    a.save(tmp_path / "r.npz")
    b = Reservoir.load(tmp_path / "r.npz")
    for res in (a, b):
        _offer(res, 1_000, 3_000, n_envs=4)
    for x, y in zip(a.transitions(), b.transitions(), strict=True):
        np.testing.assert_array_equal(x, y)


def test_loads_the_format_of_earlier_versions(tmp_path):
    # Earlier versions saved W, the next replacement's position and unused uniforms; such a file
    # continues as a full, aligned sample.
    import json

    rng = np.random.default_rng(1)
    ids = np.arange(20, 30)
    np.savez(
        tmp_path / "old.npz",
        seen=np.int64(100),
        capacity=np.int64(10),
        w=np.float64(0.9),
        next_accept=np.int64(104),
        rng_state=np.array(json.dumps(rng.bit_generator.state)),
        uniforms=np.array([0.5, 0.25]),
        obs=ids[:, None].astype(np.float32),
        actions=ids,
        rewards=ids.astype(np.float32),
        next_obs=ids[:, None] + 0.5,
        dones=(ids % 2).astype(np.float32),
    )
    res = Reservoir.load(tmp_path / "old.npz")
    np.testing.assert_array_equal(res.transitions().actions, ids)
    _offer(res, 100, 2_000, n_envs=4)
    tr = res.transitions()
    assert res.seen == 2_000 and len(tr.obs) == 10
    np.testing.assert_allclose(tr.next_obs[:, 0], tr.obs[:, 0] + 0.5)
    assert (tr.obs[:, 0] >= 104).sum() >= 5  # replacements happened after the saved position


def test_recorder_keeps_terminal_observations_and_marks_only_terminations():
    from trainer.envs import build_vec_env

    res = Reservoir(10_000, seed=0)  # keeps every transition, in stream order
    spec = {"id": "CartPole-v1", "kwargs": {"max_episode_steps": 15}, "wrappers": []}
    venv = build_vec_env(spec, n_envs=2, seed=0, reservoir=res)
    obs = venv.reset()
    expected, kinds = [], {"terminated": 0, "truncated": 0}
    for t in range(80):
        actions = np.array([1, t % 2])  # env 0 falls over; env 1 balances into the time limit
        new_obs, rewards, dones, infos = venv.step(actions)
        for i in range(2):
            truncated = bool(infos[i].get("TimeLimit.truncated", False))
            if dones[i]:
                kinds["truncated" if truncated else "terminated"] += 1
            nxt = infos[i]["terminal_observation"] if dones[i] else new_obs[i]
            expected.append(
                (obs[i], actions[i], rewards[i], nxt, float(dones[i] and not truncated))
            )
        obs = new_obs
    venv.close()
    assert kinds["terminated"] > 0 and kinds["truncated"] > 0
    tr = res.transitions()
    assert len(tr.obs) == len(expected) == 160
    for field, column in zip(tr, zip(*expected, strict=True), strict=True):
        np.testing.assert_allclose(field, np.array(column, dtype=field.dtype))


def _pong_reservoir(capacity: int, steps: int, seed: int = 0) -> Reservoir:
    """A reservoir fed by the trainer's real Atari env: (4, 84, 84) uint8 stacked frames."""
    from seerl.envspec import atari_spec
    from trainer.envs import build_vec_env

    res = Reservoir(capacity, seed=seed)
    spec = atari_spec("PongNoFrameskip-v4", max_episode_steps=120)  # episode ends included
    venv = build_vec_env(spec, n_envs=2, seed=seed, reservoir=res, clip_reward=True)
    venv.reset()
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        venv.step(rng.integers(0, venv.action_space.n, size=2))
    venv.close()
    return res


def _old_layout(res: Reservoir, path) -> None:
    """What Reservoir.save wrote before frames were stored once: every field, uncompressed."""
    import json

    res.transitions()  # moves the staged rows into the sample, as save does
    data = {f: a[: len(res)] for f, a in res.arrays.items()}
    np.savez(
        path,
        seen=np.int64(res.seen),
        capacity=np.int64(res.capacity),
        w=np.float64(res.w),
        tail=np.int64(res._tail),
        next_accept=np.int64(res.next_accept),
        ahead_positions=np.asarray(res._positions, dtype=np.int64),
        ahead_slots=np.asarray(res._slots, dtype=np.int64),
        rng_state=np.array(json.dumps(res.rng.bit_generator.state)),
        **data,
    )


def test_stacked_frames_are_stored_once_and_read_back_bit_identical(tmp_path):
    from trainer.reservoir import load_transitions_file

    res = _pong_reservoir(capacity=100, steps=150)  # 300 transitions offered, 100 kept
    want = res.transitions()
    assert want.obs.shape == (100, 4, 84, 84) and want.obs.dtype == np.uint8
    assert want.dones.sum() == 0 and res.seen == 300  # time limits end episodes: truncations
    res.save(tmp_path / "new.npz")
    with np.load(tmp_path / "new.npz") as data:
        assert "next_obs" not in data.files and data["next_frame"].shape == (100, 84, 84)
        assert len(data["next_obs_rows"]) == 0  # s' is s shifted by one frame on every row
    got = load_transitions_file(tmp_path / "new.npz")
    for name, x, y in zip(want._fields, want, got, strict=True):
        assert x.dtype == y.dtype and x.shape == y.shape, name
        np.testing.assert_array_equal(x, y, err_msg=name)
    back = Reservoir.load(tmp_path / "new.npz")
    for x, y in zip(want, back.transitions(), strict=True):
        np.testing.assert_array_equal(x, y)
    # Far smaller than the same sample in the earlier layout (every frame 8 times, uncompressed).
    _old_layout(res, tmp_path / "old.npz")
    assert (tmp_path / "new.npz").stat().st_size < (tmp_path / "old.npz").stat().st_size / 4


def test_rows_whose_next_obs_is_not_a_shift_keep_it_whole(tmp_path):
    from trainer.reservoir import decode_sample, encode_sample

    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (21, 84, 84), dtype=np.uint8)
    obs = np.stack([frames[i : i + 4] for i in range(16)])  # (16, 4, 84, 84)
    next_obs = np.stack([frames[i + 1 : i + 5] for i in range(16)])
    next_obs[[3, 9]] = rng.integers(0, 256, (2, 4, 84, 84), dtype=np.uint8)  # not shifts
    arrays = {
        "obs": obs,
        "actions": np.arange(16),
        "rewards": np.ones(16, np.float32),
        "next_obs": next_obs,
        "dones": np.zeros(16, np.float32),
    }
    stored = encode_sample(arrays)
    assert stored["next_obs_rows"].tolist() == [3, 9]
    np.savez_compressed(tmp_path / "s.npz", **stored)
    with np.load(tmp_path / "s.npz") as data:
        back = decode_sample(data)
    for key, value in arrays.items():
        np.testing.assert_array_equal(back[key], value, err_msg=key)
        assert back[key].dtype == value.dtype


def test_frames_saved_in_the_earlier_layout_still_load_and_continue(tmp_path):
    a = _pong_reservoir(capacity=40, steps=60, seed=1)
    _old_layout(a, tmp_path / "old.npz")
    a.save(tmp_path / "new.npz")
    old, new = Reservoir.load(tmp_path / "old.npz"), Reservoir.load(tmp_path / "new.npz")
    for x, y, z in zip(a.transitions(), old.transitions(), new.transitions(), strict=True):
        np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(x, z)
    frame = np.zeros((2, 4, 84, 84), np.uint8)
    for step in range(300):  # both continue sampling exactly as the reservoir they came from
        for res in (a, old, new):
            res.add(frame + step % 256, np.array([step, step]), np.zeros(2), frame, np.zeros(2))
    for x, y, z in zip(a.transitions(), old.transitions(), new.transitions(), strict=True):
        np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(x, z)
