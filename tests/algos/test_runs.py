"""Tiny real runs on CartPole-v1: exported policies act like ``model.predict(deterministic=True)``,
save/load round-trips, selection inputs, and the trainer's cycles/snapshots/resume through their
records in ``trainer.learners.registry.LEARNERS``."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.env_util import make_vec_env

from seerl.policies import build_member
from seerl.spaces import space_from_json, space_to_json
from tests.algos.chunked_evaluators import EXTRA_EVALUATORS
from trainer.learners.algos import ACER, ACKTR, Rainbow
from trainer.learners.error_terms import evaluate_snapshot
from trainer.learners.registry import LEARNERS
from trainer.types import Transitions

torch.set_num_threads(1)

TINY = {
    "rainbow": dict(
        learning_starts=100, buffer_size=2000, batch_size=16, train_freq=4,
        target_update_interval=100, v_min=0.0, v_max=50.0, atoms=11,
        policy_kwargs={"net_arch": [16, 16]},
    ),
    "rainbow_q": dict(
        learning_starts=100, buffer_size=2000, batch_size=16, train_freq=4,
        target_update_interval=100, atoms=1, policy_kwargs={"net_arch": [16, 16]},
    ),
    "acer": dict(n_steps=10, buffer_size=2000, replay_start=100, policy_kwargs={"net_arch": [16]}),
    "acktr": dict(n_steps=10, policy_kwargs={"net_arch": [16, 16]}),
}  # fmt: skip
CLASSES = {"rainbow": Rainbow, "rainbow_q": Rainbow, "acer": ACER, "acktr": ACKTR}


def tiny_model(kind: str, steps: int = 600):
    env = make_vec_env("CartPole-v1", n_envs=2, seed=0)
    model = CLASSES[kind]("MlpPolicy", env, seed=0, device="cpu", **TINY[kind])
    return model.learn(steps)


def observations(n: int = 128) -> np.ndarray:
    rng = np.random.default_rng(1)
    return (rng.standard_normal((n, 4)) * [1.0, 1.0, 0.1, 1.0]).astype(np.float32)


def exported_actions(kind: str, model, obs: np.ndarray) -> np.ndarray:
    spec, tensors = LEARNERS[kind.split("_")[0]].exporter(model)
    env = gym.make("CartPole-v1")
    member = build_member(
        spec,
        space_from_json(space_to_json(env.observation_space)),
        space_from_json(space_to_json(env.action_space)),
        tensors,
    )
    with torch.no_grad():
        return member(torch.as_tensor(obs)).action.numpy()


@pytest.mark.parametrize("kind", sorted(TINY))
def test_export_matches_predict_and_save_load(kind, tmp_path):
    model = tiny_model(kind)
    obs = observations()
    expected, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(exported_actions(kind, model, obs), expected)
    spec, _ = LEARNERS[kind.split("_")[0]].exporter(model)
    assert spec["head"]["type"] == {
        "rainbow": "dueling", "rainbow_q": "dueling", "acer": "categorical", "acktr": "categorical"
    }[kind]  # fmt: skip
    model.save(tmp_path / "model.zip")
    loaded = CLASSES[kind].load(tmp_path / "model.zip", device="cpu")
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], expected)


@pytest.mark.parametrize("kind", ["rainbow", "acer", "acktr"])
def test_selection_inputs(kind):
    model = tiny_model(kind, steps=300)
    obs = observations(40)
    rng = np.random.default_rng(2)
    transitions = Transitions(
        obs=obs,
        actions=rng.integers(0, 2, 40),
        rewards=np.ones(40, np.float32),
        next_obs=observations(41)[1:],
        dones=(rng.random(40) < 0.1).astype(np.float32),
    )
    ev = evaluate_snapshot(model, kind, transitions)  # what selection runs
    np.testing.assert_array_equal(ev.actions, model.predict(obs, deterministic=True)[0])
    assert ev.distribution.kind == "categorical" and ev.distribution.logits.shape == (40, 2)
    assert ev.errors.shape == (40,) and np.isfinite(ev.errors).all()


def test_acktr_rate_schedule_drives_kfac():
    env = make_vec_env("CartPole-v1", n_envs=2, seed=0)
    model = ACKTR(
        "MlpPolicy", env, learning_rate=lambda p: 0.05 + 0.05 * p, n_steps=10, seed=0, device="cpu"
    )
    model.learn(200)
    group = model.policy.optimizer.param_groups[0]
    assert group["lr_ref"] == pytest.approx(0.1)
    # SB3's _update_learning_rate wrote the schedule's last value (progress_remaining 0)
    assert group["lr"] == pytest.approx(0.05)


@pytest.mark.parametrize("algo", ["rainbow", "acer", "acktr"])
def test_trainer_cycles_snapshots_and_resume(algo, tmp_path):
    from trainer.config import TrainRequest
    from trainer.snapshots.store import list_snapshots, load_snapshot_model
    from trainer.training.train import resolve_config, train

    settings = {k: v for k, v in TINY[algo].items()}
    if algo == "rainbow":
        settings.update(buffer_size=1000)
    config = resolve_config(TrainRequest(
        "CartPole-v1", algo, 600, cycles=2, members=2, n_envs=2, settings=settings,
        progress_bar=False,
    ))  # fmt: skip

    class Stop(Exception):
        pass

    def stop_after_first(record):
        raise Stop

    with pytest.raises(Stop):
        train(config, tmp_path / "run", on_snapshot=stop_after_first)
    assert [r["cycle"] for r in list_snapshots(tmp_path / "run")] == [1]
    train(config, tmp_path / "run", resume=True)
    records = list_snapshots(tmp_path / "run")
    assert [r["cycle"] for r in records] == [1, 2]
    assert records[1]["step"] >= 600
    model, _ = load_snapshot_model(tmp_path / "run", 2)
    assert model.num_timesteps == records[1]["step"]
    obs = observations(16)
    np.testing.assert_array_equal(
        exported_actions(algo, model, obs), model.predict(obs, deterministic=True)[0]
    )


def test_acktr_box_actions_export_as_gaussian():
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=0)
    model = ACKTR("MlpPolicy", env, n_steps=10, seed=0, device="cpu").learn(200)
    spec, tensors = LEARNERS["acktr"].exporter(model)
    assert spec["head"]["type"] == "gaussian"
    raw = gym.make("Pendulum-v1")
    member = build_member(
        spec,
        space_from_json(space_to_json(raw.observation_space)),
        space_from_json(space_to_json(raw.action_space)),
        tensors,
    )
    obs = np.random.default_rng(0).standard_normal((20, 3)).astype(np.float32)
    with torch.no_grad():
        actions = member(torch.as_tensor(obs)).action.numpy()
    np.testing.assert_allclose(actions, model.predict(obs, deterministic=True)[0], atol=1e-6)


def test_acer_trust_region_without_binding_is_the_plain_gradient(tmp_path):
    """delta so large that the projection never binds: z* = g, so the update through phi must
    equal the plain one (it did not when log pi bypassed phi)."""
    model = tiny_model("acer", steps=200)
    seg = model.replay_buffer.latest(10)
    model.save(tmp_path / "acer.zip")
    params = []
    for trust_region in (True, False):
        copy = ACER.load(tmp_path / "acer.zip", device="cpu", trust_region=trust_region, delta=1e9)
        copy.update(seg)
        params.append(torch.cat([p.detach().flatten() for p in copy.policy.online_parameters()]))
    torch.testing.assert_close(params[0], params[1], rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("kind", ["rainbow", "acer", "acktr"])
def test_trainer_selection_hook_matches_own_evaluator(kind):
    model = tiny_model(kind, steps=200)
    obs = observations(30)
    tr = Transitions(obs, np.ones(30, int), np.ones(30, np.float32), obs[::-1].copy(), np.zeros(30))
    ours, theirs = EXTRA_EVALUATORS[kind](model, tr), evaluate_snapshot(model, kind, tr)
    np.testing.assert_array_equal(ours.actions, theirs.actions)
    np.testing.assert_allclose(ours.errors, theirs.errors, rtol=1e-5, atol=1e-5)
