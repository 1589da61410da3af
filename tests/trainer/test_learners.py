"""The learner registry: every record is complete, and a real tiny model of each learner exports
and evaluates through its own record (trainer.learners.registry.LEARNERS)."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.env_util import make_vec_env

from seerl.policies import HEAD_TYPES, build_member
from seerl.spaces import space_from_json, space_to_json
from tests.selection.test_error_terms import random_transitions
from tests.trainer.helpers import tiny_settings
from trainer.learners.error_terms import evaluate_snapshot
from trainer.learners.record import ACTION_KINDS, Learner
from trainer.learners.registry import LEARNERS, check_algo_fits, export_policy, get_algo
from trainer.presets import zoo

ENVS = {"discrete": "CartPole-v1", "box": "Pendulum-v1"}
CASES = [(name, kind) for name, rec in LEARNERS.items() for kind in rec.actions]


@pytest.mark.parametrize("name", sorted(LEARNERS))
def test_every_record_is_complete(name: str) -> None:
    rec = LEARNERS[name]
    assert rec.name == name and get_algo(name.upper()) is rec
    assert isinstance(rec.cls, type) and callable(rec.cls.load)
    assert rec.actions and set(rec.actions) <= set(ACTION_KINDS)
    assert rec.heads and set(rec.heads) <= set(HEAD_TYPES), rec.heads
    assert callable(rec.exporter) and callable(rec.error_terms)
    assert rec.alpha0 > 0 and rec.alpha0 == rec.alpha0
    # the project's presets only where RL Zoo has none
    assert bool(rec.presets) == (name not in zoo.ZOO_ALGOS)
    assert set(rec.presets) <= {"classic", "mujoco", "atari"}


def test_a_record_is_keyword_only_and_checks_its_fields() -> None:
    rec = LEARNERS["a2c"]
    with pytest.raises(TypeError):
        Learner("x", rec.cls, ("box",), True, 1e-3, ("gaussian",), rec.exporter, rec.error_terms)  # type: ignore[misc]
    with pytest.raises(ValueError, match="actions must be some of"):
        dataclasses.replace(rec, actions=("multibinary",))
    with pytest.raises(ValueError, match="must be callables"):
        dataclasses.replace(rec, exporter=None)


@pytest.mark.parametrize(("name", "kind"), CASES)
def test_a_tiny_model_exports_and_evaluates_through_its_record(name: str, kind: str) -> None:
    rec = LEARNERS[name]
    env = make_vec_env(ENVS[kind], n_envs=1, seed=0)
    assert check_algo_fits(name, env.action_space) is rec
    model = rec.cls("MlpPolicy", env, seed=0, device="cpu", **tiny_settings(name))

    spec, tensors = rec.exporter(model)
    assert spec["head"]["type"] in rec.heads
    again = export_policy(model, name)  # the trainer's path goes through the record too
    assert again[0] == spec and again[1].keys() == tensors.keys()
    raw = gym.make(ENVS[kind])
    member = build_member(
        spec,
        space_from_json(space_to_json(raw.observation_space)),
        space_from_json(space_to_json(raw.action_space)),
        tensors,
    )
    tr = random_transitions(raw, 24)
    ev = evaluate_snapshot(model, name, tr, chunk_size=10)
    expected, _ = model.predict(tr.obs, deterministic=True)
    np.testing.assert_allclose(ev.actions, expected, atol=1e-5)
    with torch.no_grad():
        served = member(torch.as_tensor(tr.obs)).action.numpy()
    np.testing.assert_allclose(served, expected, atol=1e-5)
    assert ev.errors.shape == (24,) and np.isfinite(ev.errors).all()


def test_fitting_is_read_from_the_records() -> None:
    with pytest.raises(ValueError, match=r"does not fit a box action space; .*'acktr'"):
        check_algo_fits("dqn", gym.spaces.Box(-1.0, 1.0, (1,)))
