"""Presets from RL Zoo's installed hyperparams/*.yml per env id: values, sources, refusals, CLI,
and the schedules a plain run and a SEERL run follow (tiny real CartPole runs)."""

from __future__ import annotations

import importlib.util
import json
import logging
import pickle
from pathlib import Path

import pytest
import torch
import yaml
from stable_baselines3.common.noise import OrnsteinUhlenbeckActionNoise
from stable_baselines3.common.sb2_compat.rmsprop_tf_like import RMSpropTFLike

from seerl.cli import main
from tests.trainer.helpers import read_progress
from trainer.config import TrainConfig, TrainRequest
from trainer.envs import default_env_spec, env_family
from trainer.learners.record import ACTIVATION_FNS, sb3_kwargs
from trainer.learners.registry import LEARNERS
from trainer.presets import zoo
from trainer.presets.literals import parse_literal
from trainer.presets.resolve import PRESETS, constructor_arguments, resolve_settings
from trainer.schedule import (
    ConstantRate,
    LinearRate,
    cyclic_cosine_lr,
    parse_schedule,
    scheduled_setting,
    usual_rate,
)
from trainer.snapshots.store import load_config
from trainer.training.train import resolve_config, train

ZOO_DIR = Path(next(iter(importlib.util.find_spec("rl_zoo3").submodule_search_locations)))


def zoo_yaml(algo: str) -> dict:
    """The installed file, read here on its own (not through trainer.presets.zoo)."""
    return yaml.safe_load((ZOO_DIR / "hyperparams" / f"{algo}.yml").read_text())


def zoo_policy_kwargs(text: str) -> dict:
    """What RL Zoo itself builds from a policy_kwargs string: it evals it with torch's nn in scope.
    Only the test does this, on the installed files, as the reference the parser must match."""
    scope = {"__builtins__": {"dict": dict}, "nn": torch.nn, "RMSpropTFLike": RMSpropTFLike}
    return eval(text, scope)


def table_of(env_id: str, algo: str, layers=()) -> dict:
    return resolve_settings(env_id, algo, env_family(env_id), layers).table()


def assert_matches_zoo(table: dict, algo: str, entry: str, env_id: str) -> None:
    """Every key of the zoo entry is in the table: passed through, mapped, or ignored."""
    raw = zoo_yaml(algo)[entry]
    source = f"rl_zoo3 hyperparams/{algo}.yml: {entry}"
    for key, value in raw.items():
        if key == "learning_rate":
            schedule, alpha0 = (
                ("linear", float(value[4:])) if isinstance(value, str) else ("constant", value)
            )
            assert table["alpha0"]["value"] == pytest.approx(alpha0)
            assert table["lr_schedule"]["value"] == schedule
            assert table["alpha0"]["source"].startswith(source)
        elif key == "policy_kwargs":
            built = sb3_kwargs(
                {"policy_kwargs": table[key]["value"]}, algo=algo, action_space=None
            )["policy_kwargs"]
            assert built == zoo_policy_kwargs(value)
        elif key == "normalize":
            assert value is True  # the sampled entries use the plain form
            assert table["normalize"]["value"] is True
            assert table["normalize_reward"]["value"] is True  # VecNormalize()'s default
        elif key == "noise_type":
            assert table["action_noise_type"]["value"] == value
            assert table["action_noise_sigma"]["value"] == raw["noise_std"]
        elif key == "noise_std":
            continue
        elif key == "env_wrapper":
            assert value == ["stable_baselines3.common.atari_wrappers.AtariWrapper"]
            assert table["clip_reward"]["value"] is True
        elif key in zoo.IGNORED:
            assert (table[key]["value"], table[key]["ignored"]) == (value, zoo.IGNORED[key])
            assert table[key]["source"].startswith(source)
        else:
            assert table[key]["value"] == value, key
            assert table[key]["source"].startswith(source), key
    if entry != env_id and entry != "atari":
        assert all(
            f"(for {env_id})" in row["source"]
            for row in table.values()
            if "rl_zoo3" in row["source"]
        )


@pytest.mark.parametrize(
    ("env_id", "algo", "entry"),
    [
        ("LunarLander-v3", "a2c", "LunarLander-v3"),
        ("Hopper-v5", "sac", "Hopper-v4"),
        ("HalfCheetah-v5", "ppo", "HalfCheetah-v4"),
        ("CartPole-v1", "ppo", "CartPole-v1"),
        ("ALE/Pong-v5", "a2c", "atari"),
        ("PongNoFrameskip-v4", "dqn", "atari"),
        ("Pendulum-v1", "td3", "Pendulum-v1"),
        ("Hopper-v5", "td3", "Hopper-v4"),
    ],
)
def test_resolved_settings_follow_the_zoo_yaml(env_id, algo, entry):
    assert_matches_zoo(table_of(env_id, algo), algo, entry, env_id)


def test_lunar_lander_a2c_is_not_cartpoles():
    table = table_of("LunarLander-v3", "a2c")
    cartpole = table_of("CartPole-v1", "a2c")
    raw = zoo_yaml("a2c")["LunarLander-v3"]
    assert table["gamma"]["value"] == raw["gamma"] != cartpole.get("gamma", {}).get("value")
    assert (
        table["lr_schedule"]["value"] == "linear" and cartpole["lr_schedule"]["value"] == "constant"
    )
    assert table["alpha0"]["source"] == (
        f"rl_zoo3 hyperparams/a2c.yml: LunarLander-v3 (learning_rate: {raw['learning_rate']!r})"
    )


def test_atari_ids_use_the_generic_entry_and_the_env_spec_takes_its_stack():
    for env_id in ("ALE/Pong-v5", "PongNoFrameskip-v4"):
        assert env_family(env_id) == "atari"
        assert zoo.find_entry(env_id, "ppo", "atari").key == "atari"
    table = table_of("ALE/Pong-v5", "ppo")
    assert table["policy"]["value"] == "CnnPolicy"
    assert table["frame_stack"] == {"value": 4, "source": "rl_zoo3 hyperparams/ppo.yml: atari"}
    assert table["clip_range"]["value"] == zoo_yaml("ppo")["atari"]["clip_range"]  # lin_0.1 kept
    spec = default_env_spec("ALE/Pong-v5", "atari", frame_stack=2)
    assert spec["wrappers"][-1] == {
        "name": "frame_stack",
        "kwargs": {"stack_size": 2, "padding_type": "zero"},
    }


def test_version_fallback_is_in_the_sources_and_the_log(caplog):
    with caplog.at_level(logging.WARNING, logger="seerl.trainer"):
        resolved = resolve_settings("Hopper-v5", "sac", "mujoco")
    assert (
        resolved.sources["learning_starts"]
        == "rl_zoo3 hyperparams/sac.yml: Hopper-v4 (for Hopper-v5)"
    )
    assert "lists Hopper-v4, not Hopper-v5" in caplog.text
    # The nearest listed version: InvertedPendulum-v2 for v5, the only one.
    assert zoo.find_entry("InvertedPendulum-v5", "ppo", "mujoco").key == "InvertedPendulum-v2"
    assert zoo.find_entry("CartPole-v1", "ppo", "classic").note is None


def test_no_zoo_entry_falls_back_to_the_family_preset(caplog):
    with caplog.at_level(logging.WARNING, logger="seerl.trainer"):
        table = table_of("Reacher-v5", "sac")
    assert "has no entry for Reacher-v5" in caplog.text and "mujoco preset" in caplog.text
    assert table["learning_starts"] == {
        "value": PRESETS[("sac", "mujoco")]["learning_starts"],
        "source": "project preset (sac, mujoco)",
    }


@pytest.mark.parametrize("algo", ["rainbow", "acer", "acktr"])
def test_learners_the_zoo_lacks_keep_the_project_presets(algo, caplog):
    with caplog.at_level(logging.WARNING, logger="seerl.trainer"):
        table = table_of("CartPole-v1", algo)
    assert caplog.text == ""  # not a fallback: their only preset
    assert table["n_envs"] == {
        "value": PRESETS[(algo, "classic")]["n_envs"],
        "source": f"project preset ({algo}, classic)",
    }


COVERED = [
    (algo, entry, raw["policy_kwargs"])
    for algo in zoo.ZOO_ALGOS
    for entry, raw in zoo_yaml(algo).items()
    if isinstance(raw.get("policy_kwargs"), str)
]


def test_every_zoo_policy_kwargs_string_parses_or_is_refused_by_name():
    assert len(COVERED) > 50  # the installed files were found and read
    parsed = 0
    for algo, entry, text in COVERED:
        what = f"{algo}.yml {entry}: policy_kwargs"
        try:
            kwargs = parse_literal(text, names=zoo.POLICY_NAMES, what=what)
        except ValueError as exc:
            assert str(exc).startswith(what), exc
            continue
        built = sb3_kwargs({"policy_kwargs": kwargs}, algo=algo, action_space=None)
        assert built["policy_kwargs"] == zoo_policy_kwargs(text), (algo, entry)
        parsed += 1
    assert parsed == len(COVERED)  # today every string in the zoo's files parses


def entry(values: dict, algo: str = "ppo") -> zoo.ZooEntry:
    return zoo.ZooEntry(algo, "Some-v1", "Some-v1", values)


def translate(values: dict, algo: str = "ppo", family: str = "classic"):
    known = constructor_arguments(LEARNERS[algo])
    return zoo.translate(entry(values, algo), family=family, known=known)


@pytest.mark.parametrize(
    ("values", "message"),
    [
        (
            {"env_wrapper": "minigrid.wrappers.FlatObsWrapper"},
            "Some-v1: env_wrapper='minigrid.wrappers.FlatObsWrapper' is not supported",
        ),
        (
            {"env_wrapper": ["sb3_contrib.common.wrappers.TimeFeatureWrapper"]},
            "env_wrapper=['sb3_contrib.common.wrappers.TimeFeatureWrapper'] is not supported",
        ),
        (
            {"normalize": "{'norm_obs': False, 'norm_reward': True}"},
            "rewards only together with observations",
        ),
        ({"policy": "MultiInputPolicy"}, "policy='MultiInputPolicy' is not supported"),
        ({"frame_stack": 2}, "frame_stack=2 is not supported: frame stacking is part of the Atari"),
        ({"learning_rate": "cosine_1e-3"}, "expected a number or lin_<number>"),
        (
            {"policy_kwargs": "dict(activation_fn=lambda x: x)"},
            "unsupported expression 'lambda x: x'",
        ),
        ({"noise_type": "pink"}, "noise_type='pink' is not supported"),
        ({"warmup_frames": 10}, "warmup_frames=10 is not supported: not a ppo hyperparameter"),
    ],
)
def test_zoo_keys_the_trainer_cannot_honour_are_refused(values, message):
    with pytest.raises(ValueError, match=r"^rl_zoo3 hyperparams/ppo\.yml: Some-v1") as exc:
        translate(values)
    assert message in str(exc.value)


def test_her_replay_buffer_is_refused():
    with pytest.raises(ValueError, match="replay_buffer_class='HerReplayBuffer' is not supported"):
        translate({"replay_buffer_class": "HerReplayBuffer"}, algo="sac")


def test_zoo_mappings():
    by_key = {s.key: s for s in translate({"normalize": "dict(norm_obs=True, norm_reward=False)"})}
    assert (by_key["normalize"].value, by_key["normalize_reward"].value) == (True, False)
    noise = {
        s.key: s.value
        for s in translate({"noise_type": "ornstein-uhlenbeck", "noise_std": 0.5}, "td3")
    }
    assert noise == {"action_noise_type": "ornstein-uhlenbeck", "action_noise_sigma": 0.5}
    alone = translate({"noise_std": 0.5}, "td3")
    assert alone[0].ignored and "only together with noise_type" in alone[0].ignored
    sde = translate({"use_sde": True, "sde_sample_freq": 4})
    assert all(s.ignored and "gSDE" in s.ignored for s in sde)


def test_settings_carry_their_source_through_config_and_set(tmp_path):
    config = tmp_path / "over.toml"
    config.write_text("gamma = 0.9\n[policy_kwargs]\nnet_arch = [32]\n")
    layers = [(f"--config {config}", {"gamma": 0.9, "policy_kwargs": {"net_arch": [32]}}),
              ("--set", {"n_steps": 16})]  # fmt: skip
    table = table_of("HalfCheetah-v5", "ppo", layers)
    assert table["gamma"] == {"value": 0.9, "source": f"--config {config}"}
    assert table["n_steps"] == {"value": 16, "source": "--set"}
    assert table["policy_kwargs"]["value"]["net_arch"] == [32]
    assert table["policy_kwargs"]["value"]["log_std_init"] == -2  # the zoo's, merged
    assert table["policy_kwargs"]["source"].endswith(f"; --config {config} (net_arch)")
    with pytest.raises(ValueError, match="lr_schedule='cosine'"):
        table_of("CartPole-v1", "ppo", [("--set", {"lr_schedule": "cosine"})])
    with pytest.raises(ValueError, match="clip_range: expected a number or lin_"):
        table_of("CartPole-v1", "ppo", [("--set", {"clip_range": "lin_x"})])


def test_presets_cli_prints_the_table_as_json(tmp_path, capsys):
    toml = tmp_path / "f.toml"
    toml.write_text("ent_coef = 0.5\n")
    assert main(["presets", "LunarLander-v3", "--algo", "a2c", "--config", str(toml),
                 "--set", "n_steps=16"]) == 0  # fmt: skip
    table = json.loads(capsys.readouterr().out)
    layers = [(f"--config {toml}", {"ent_coef": 0.5}), ("--set", {"n_steps": 16})]
    # a SEERL run's table: alpha0 by the rule (1x this linear preset), the rule in its source
    family = env_family("LunarLander-v3")
    assert table == resolve_settings("LunarLander-v3", "a2c", family, layers, cyclic=True).table()
    assert table["alpha0"]["source"].endswith("equals the linear preset's mean over the run")
    gamma = zoo_yaml("a2c")["LunarLander-v3"]["gamma"]
    assert table["gamma"] == {
        "value": gamma,
        "source": "rl_zoo3 hyperparams/a2c.yml: LunarLander-v3",
    }
    assert (
        table["ent_coef"]["source"] == f"--config {toml}" and table["n_steps"]["source"] == "--set"
    )
    # a refused zoo entry: exit status 2, the message names the file, entry, key and value
    assert main(["presets", "CarRacing-v3", "--algo", "ppo"]) == 2
    err = capsys.readouterr().err
    assert "rl_zoo3 hyperparams/ppo.yml: CarRacing-v3: env_wrapper=" in err and "FrameSkip" in err
    assert main(["presets", "NoSuchEnv-v0", "--algo", "ppo"]) == 2
    assert "unknown env" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["presets", "--help"])
    assert "--set" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "presets" in capsys.readouterr().out


def test_schedules():
    assert LinearRate(8.3e-4)(0.25) == pytest.approx(8.3e-4 * 0.25)
    assert pickle.loads(pickle.dumps(LinearRate(0.1)))(0.5) == pytest.approx(0.05)
    assert parse_schedule("lin_8.3e-4", what="lr") == ("linear", 8.3e-4)
    assert parse_schedule(3e-4, what="lr") == ("constant", 3e-4)
    assert isinstance(usual_rate(1e-3, "constant"), ConstantRate)
    assert scheduled_setting("lin_0.2", what="clip_range", usual=False) == 0.2
    assert scheduled_setting("lin_0.2", what="clip_range", usual=True)(0.5) == pytest.approx(0.1)
    with pytest.raises(ValueError, match="unknown schedule"):
        usual_rate(1e-3, "cosine")


def test_sb3_kwargs_build_the_zoo_classes():
    import gymnasium as gym

    space = gym.spaces.Box(-1, 1, (2,))
    kwargs = sb3_kwargs(
        {"policy_kwargs": {"optimizer_class": "RMSpropTFLike", "activation_fn": "gelu"},
         "action_noise_sigma": 0.5, "action_noise_type": "ornstein-uhlenbeck",
         "train_freq": [1, "episode"]},
        algo="td3", action_space=space,
    )  # fmt: skip
    assert kwargs["policy_kwargs"] == {
        "optimizer_class": RMSpropTFLike,
        "activation_fn": torch.nn.GELU,
    }
    assert isinstance(kwargs["action_noise"], OrnsteinUhlenbeckActionNoise)
    assert kwargs["train_freq"] == (1, "episode")


TINY_PPO = ["--set", "n_epochs=2", "--no-progress"]


def test_seerl_run_cycles_the_zoo_rate_and_holds_clip_range(tmp_path, capsys):
    """CartPole PPO's zoo entry: learning_rate lin_0.001, clip_range lin_0.2. SEERL: Eq. 1 from
    alpha_0 = 0.001 and clip_range 0.2 throughout; the table is logged and kept in config.json."""
    out = tmp_path / "run"
    args = ["train", "CartPole-v1", "--algo", "ppo", "--timesteps", "1024", "--cycles", "2",
            "--members", "1", "--out", str(out), *TINY_PPO]  # fmt: skip
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "rl_zoo3 hyperparams/ppo.yml: CartPole-v1 (learning_rate: 'lin_0.001')" in err
    config = load_config(out)
    assert (config.alpha0, config.lr_schedule, config.n_envs) == (0.001, "linear", 8)
    assert config.resolved_settings["n_epochs"] == {"value": 2, "source": "--set"}
    rows = read_progress(out)
    assert len(rows) >= 3
    for row in rows:
        t = int(float(row["time/total_timesteps"]))
        lr = cyclic_cosine_lr(t, alpha0=0.001, total=1024, cycles=2)
        assert float(row["train/learning_rate"]) == pytest.approx(lr)
        assert float(row["train/clip_range"]) == pytest.approx(0.2)
    # The run's config resolves again to the same JSON (the grid runner's resume test).
    again = resolve_config(TrainRequest(
        "CartPole-v1", "ppo", 1024, cycles=2, members=1,
        layers=(("--set", {"n_epochs": 2}),), progress_bar=False,
    ))  # fmt: skip
    assert json.loads((out / "config.json").read_text()) == again.to_json()
    assert TrainConfig.from_json(again.to_json()) == again


def test_plain_run_follows_the_zoo_linear_schedule(tmp_path):
    config = resolve_config(TrainRequest(
        "CartPole-v1", "ppo", 1024, cycles=1, members=1, baseline="independent",
        settings={"n_epochs": 2}, progress_bar=False,
    ))  # fmt: skip
    train(config, tmp_path / "run")
    rows = read_progress(tmp_path / "run")
    assert len(rows) >= 3
    for row in rows:
        progress_remaining = 1.0 - float(row["time/total_timesteps"]) / 1024
        assert float(row["train/learning_rate"]) == pytest.approx(0.001 * progress_remaining)
        assert float(row["train/clip_range"]) == pytest.approx(0.2 * progress_remaining)


@pytest.mark.parametrize("name", sorted(zoo.POLICY_NAMES))
def test_every_zoo_name_builds_the_class_it_names(name):
    json_name = zoo.POLICY_NAMES[name]
    key = "activation_fn" if json_name in ACTIVATION_FNS else "optimizer_class"
    built = sb3_kwargs({"policy_kwargs": {key: json_name}}, algo="ppo", action_space=None)
    assert built["policy_kwargs"][key].__name__ == name.rpartition(".")[2]
