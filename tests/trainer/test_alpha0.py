"""One name and one rule for alpha_0; the schedule a plain run records; B2's own seeds."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from seerl.cli import main
from seerl.lr_schedule import LrSchedule, read_schedule
from trainer.config import TrainConfig, TrainRequest
from trainer.seeds import member_seeds, mixed_member_seeds
from trainer.selection.bundle import run_schedule
from trainer.snapshots.store import load_config
from trainer.training.train import resolve_config


@pytest.mark.parametrize(
    ("env_id", "algo", "preset", "schedule"),
    [
        ("Pendulum-v1", "sac", 1e-3, "constant"),  # RL Zoo: learning_rate 0.001
        ("LunarLander-v3", "a2c", 8.3e-4, "linear"),  # RL Zoo: lin_0.00083
        ("CartPole-v1", "ppo", 1e-3, "linear"),  # RL Zoo: lin_0.001
    ],
)
def test_alpha0_rule_matches_the_presets_mean_rate(
    env_id: str, algo: str, preset: float, schedule: str
) -> None:
    factor = 2.0 if schedule == "constant" else 1.0
    seerl = resolve_config(TrainRequest(env_id, algo, 10_000, progress_bar=False))
    assert seerl.alpha0 == pytest.approx(factor * preset)
    assert seerl.lr_schedule == schedule
    # Eq. 1's mean over a cycle is alpha0 / 2; the preset's mean over the run is preset
    # (constant) or preset / 2 (linear decay to 0)
    preset_mean = preset if schedule == "constant" else preset / 2
    assert seerl.alpha0 / 2 == pytest.approx(preset_mean)
    source = seerl.resolved_settings["alpha0"]["source"]
    assert f"x {factor:g} for Eq. 1" in source
    for baseline in ("independent", "random-perturbation"):  # train at the preset's own rate
        other = resolve_config(
            TrainRequest(env_id, algo, 10_000, baseline=baseline, progress_bar=False)
        )
        assert other.alpha0 == pytest.approx(preset)


def test_explicit_alpha0_overrides_the_rule() -> None:
    config = resolve_config(
        TrainRequest("Pendulum-v1", "sac", 10_000, alpha0=5e-4, progress_bar=False)
    )
    assert config.alpha0 == 5e-4
    assert config.resolved_settings["alpha0"]["source"] == "--alpha0"
    config = resolve_config(
        TrainRequest(
            "Pendulum-v1",
            "sac",
            10_000,
            layers=(("--set", {"alpha0": 7e-4}),),
            progress_bar=False,
        )
    )
    assert config.alpha0 == 7e-4


def test_presets_command_prints_the_rule(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["presets", "Pendulum-v1", "--algo", "sac"]) == 0
    out = capsys.readouterr()
    table = json.loads(out.out)
    assert table["alpha0"]["value"] == pytest.approx(2e-3)
    assert "alpha0 rule: a SEERL run's alpha0 is 0.002" in out.err
    assert "preset's constant rate 0.001" in out.err


def test_a_run_directory_that_says_lr_max_still_loads(tmp_path: Path) -> None:
    config = resolve_config(TrainRequest("CartPole-v1", "a2c", 1000, progress_bar=False)).to_json()
    config["lr_max"] = config.pop("alpha0")
    for key in ("eval_episodes", "decide_episodes", "confirm_episodes"):
        config.pop(key)  # written before these existed
    (tmp_path / "config.json").write_text(json.dumps(config))
    loaded = load_config(tmp_path)
    assert loaded.alpha0 == config["lr_max"] and loaded.eval_episodes is None
    with pytest.raises(ValueError, match="unknown config keys"):
        TrainConfig.from_json({**config, "lr_maxx": 1.0})


def test_a_bundle_that_says_lr_max_still_draws_its_schedule() -> None:
    old = {"algorithm": {"lr_max": 0.1, "timesteps": 100, "cycles": 5, "baseline": "none"}}
    new = {"algorithm": {"alpha0": 0.1, "timesteps": 100, "cycles": 5, "baseline": "none"}}
    assert (
        read_schedule(old)[0] == read_schedule(new)[0] == LrSchedule("cyclic_cosine", 0.1, 100, 5)
    )


def test_plain_and_b1_on_a_linear_preset_record_what_they_trained() -> None:
    plain = resolve_config(TrainRequest(
        "LunarLander-v3", "a2c", 10_000, cycles=1, members=1, baseline="independent",
        progress_bar=False,
    ))  # fmt: skip
    schedule = run_schedule(plain)
    assert schedule is not None and schedule.type == "linear"
    # RL Zoo's alpha0 * progress_remaining over the one run
    assert schedule.rate(1) == pytest.approx(8.3e-4)
    assert schedule.rate(5_001) == pytest.approx(8.3e-4 * 0.5)
    b1 = resolve_config(
        TrainRequest("LunarLander-v3", "a2c", 10_000, cycles=5, baseline="independent")
    )
    assert run_schedule(b1).rate(2_001) == pytest.approx(8.3e-4)  # each member restarts
    seerl = resolve_config(TrainRequest("LunarLander-v3", "a2c", 10_000, progress_bar=False))
    assert run_schedule(seerl).type == "cyclic_cosine"
    constant = resolve_config(TrainRequest("Pendulum-v1", "sac", 10_000, baseline="independent"))
    assert run_schedule(constant).type == "constant"


@pytest.mark.parametrize("seed", [0, 1, 7])
def test_b2_members_never_repeat_b1s(seed: int) -> None:
    b1, b2 = member_seeds(seed, 5), mixed_member_seeds(seed, 5)
    assert not set(b1) & set(b2)
    assert mixed_member_seeds(seed, 3) == b2[:3]  # a resumed run recomputes them
    assert len(set(b2)) == 5
