"""`seerl train`: bad arguments fail at once, with a message, writing nothing; a full CLI run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from seerl.bundle import load_bundle
from seerl.cli import main
from trainer.snapshots.store import list_snapshots
from trainer.training.baselines import trained

ROOT = Path(__file__).resolve().parents[2]
TINY = ["--set", "n_steps=16", "--set", "policy_kwargs.net_arch=[8]", "--no-progress"]


def train_args(out, *extra, env="CartPole-v1", algo="a2c", timesteps="320"):
    return ["train", env, "--algo", algo, "--timesteps", timesteps, "--out", str(out), *extra]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (dict(env="NoSuchEnv-v0"), "unknown env"),
        (dict(env="Pong-v5"), "unknown env 'Pong-v5'; did you mean 'ALE/Pong-v5'?"),
        (dict(env="HalfCheetah-v9"), "did you mean 'HalfCheetah-v5'?"),
        (dict(env="Pendulum-v1", algo="dqn"), "does not fit a box action space"),
        (dict(algo="sac"), "does not fit a discrete action space"),
        (dict(extra=("--cycles", "0")), "--cycles must be in"),
        (dict(extra=("--cycles", "400")), "--cycles must be in"),
        (dict(extra=("--members", "9")), "--members must be in"),
        (dict(extra=("--set", "n_stepz=3")), "unknown a2c hyperparameters"),
        (dict(extra=("--set", "n_steps=512")), "longer than a cycle"),
        (dict(extra=("--seed", "-1")), "--seed must be a non-negative integer"),
        (dict(extra=("--set", "perturb_scale=0")), "perturb_scale must be > 0"),
        (dict(extra=("--set", "perturb_scale=lots")), "perturb_scale must be a finite number"),
        (dict(extra=("--set", "perturb_updates=0")), "perturb_updates must be an integer >= 1"),
        (
            dict(extra=("--eval-episodes", "0")),
            "--eval-episodes 0 measures no snapshot, but --selector eval-return ranks",
        ),
    ],
)
def test_bad_arguments_fail_cleanly(tmp_path, capsys, args, message):
    out = tmp_path / "run"
    extra = args.pop("extra", ())
    assert main(train_args(out, *extra, "--no-progress", **args)) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_unknown_algo_is_an_argparse_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(train_args(tmp_path / "run", algo="rainbow9"))
    assert exc.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


def test_non_empty_out_needs_resume_or_force(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert main(train_args(out, *TINY)) == 2
    assert "--resume" in capsys.readouterr().err
    assert (out / "keep.txt").read_text() == "mine"


def test_help_shows_defaults(capsys):
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    text = capsys.readouterr().out
    for flag in ("--cycles", "--members", "--baseline", "--selector", "--resume", "--set"):
        assert flag in text
    assert "(default: 5)" in text and "(default: eval-return)" in text
    assert "(default: 0)" in text  # --seed: a default of 0 is shown too


def test_help_marks_the_required_flags(capsys):
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    text = capsys.readouterr().out
    usage = text.split("\n\n")[0]
    assert "seerl train ENV_ID --algo ALGO --timesteps T --out RUN_DIR [options]" in usage
    assert "seerl train --resume RUN_DIR" in usage
    flat = " ".join(text.split())
    assert "} base learner (required unless --resume or --baseline mixed)" in flat
    assert "--timesteps T T, env steps of the whole run (required unless --resume)" in flat
    assert "--out RUN_DIR run directory to write (required unless --resume)" in flat


def test_missing_required_flags_are_named(tmp_path, capsys):
    assert main(["train", "CartPole-v1", "--algo", "a2c"]) == 2
    assert "missing --timesteps, --out (or pass --resume RUN_DIR)" in capsys.readouterr().err


def test_resume_of_a_missing_directory_says_it_does_not_exist(tmp_path, capsys):
    assert main(["train", "--resume", str(tmp_path / "nope")]) == 2
    assert f"run directory {tmp_path / 'nope'} does not exist" in capsys.readouterr().err


def test_help_says_what_each_baseline_trains(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "1000")  # no line breaks inside the names
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for name in trained():
        assert f"{name} =" in text
    assert "B3: one learner at the constant rate alpha_0" in text
    assert "SeedSequence(--seed)" in text


def test_cli_run_writes_run_dir_and_bundle(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(train_args(out, "--cycles", "2", "--members", "1", "--seed", "3", *TINY)) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["cycles"] == 2 and config["seed"] == 3
    assert config["hyperparameters"]["n_steps"] == 16
    assert len(list_snapshots(out)) == 2
    bundle = load_bundle(out / "bundle")
    selected = [int(m["index"]) for m in bundle.manifest["members"] if m.get("selected")]
    winner = bundle.manifest["decision"]["winner"]["members"]
    assert len(selected) == 1
    # the selected member and the decision's winner (it may be the other snapshot)
    assert bundle.member_indices == sorted(set(selected) | set(winner))
    assert (out / "transitions.npz").is_file()
    # The selection table ends the run: one row per snapshot, the chosen one marked.
    printed = capsys.readouterr().out
    assert "selection: eval-return, m = 1 of M = 2 snapshots" in printed
    rows = [line.split() for line in printed.splitlines() if line[:6].strip().isdigit()]
    chosen = [int(r[0]) for r in rows if r[6] == "yes"]
    assert [int(r[0]) for r in rows] == [0, 1] and chosen == selected
    assert "<- served by default" in printed
    # --force replaces, --resume of a finished run only re-selects.
    assert main(["train", "--resume", str(out), "--no-progress"]) == 0
    assert main(train_args(out, "--cycles", "2", "--force", *TINY)) == 0


def test_config_file_and_set_override(tmp_path):
    cfg = tmp_path / "over.toml"
    cfg.write_text("n_steps = 8\nent_coef = 0.01\n[policy_kwargs]\nnet_arch = [4]\n")
    out = tmp_path / "run"
    args = train_args(
        out, "--cycles", "2", "--config", str(cfg), "--set", "n_steps=16", "--no-progress"
    )
    assert main(args) == 0
    hp = json.loads((out / "config.json").read_text())["hyperparameters"]
    assert hp["n_steps"] == 16 and hp["ent_coef"] == 0.01 and hp["policy_kwargs"]["net_arch"] == [4]


def test_tensorboard_logs_when_asked(tmp_path):
    out = tmp_path / "run"
    assert main(train_args(out, "--tensorboard", "--cycles", "2", *TINY, timesteps="256")) == 0
    events = list((out / "tb").rglob("events.out.tfevents.*"))
    assert events and all(e.stat().st_size > 0 for e in events)


def test_ctrl_c_prints_the_resume_command(tmp_path):
    """A real SIGINT in a real run: exit 130 and the command that continues it."""
    out = tmp_path / "run"
    argv = train_args(out, "--cycles", "400", *TINY, timesteps="4000000")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "seerl.cli", *argv],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # SIGINT at its default, as a terminal's Ctrl-C finds it: a suite started as a background
        # job of a script inherits SIGINT ignored, and Python then never raises KeyboardInterrupt
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        first = out / "snapshots" / "cycle-1" / "snapshot.json"
        deadline = time.monotonic() + 120
        while not first.is_file() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert first.is_file(), proc.stderr.read() if proc.poll() is not None else "no snapshot"
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 130
    assert "seerl train: interrupted; " in err and "Traceback" not in err
    assert f"continue with: seerl train --resume {out}" in err
    kept = len(list_snapshots(out))
    assert kept >= 1 and f"{kept} snapshot{'' if kept == 1 else 's'} kept" in err


def test_the_selection_flags_read_the_same_in_every_command():
    import trainer.cli.imports
    import trainer.cli.select
    import trainer.cli.train
    from trainer.cli.flags import SELECTOR_HELP

    parsers = {
        "train": trainer.cli.train.build_parser("train"),
        "select": trainer.cli.select.build_parser("select"),
        "import": trainer.cli.imports.build_parser("import"),
    }
    for name, parser in parsers.items():
        actions = {a.dest: a for a in parser._actions}
        assert actions["selector"].help.startswith(SELECTOR_HELP), name
        assert actions["members"].help.startswith("m, members to select (default: "), name
        assert actions["members"].option_strings == ["--members", "-m"], name
    for name in ("select", "import"):
        actions = {a.dest: a for a in parsers[name]._actions}
        assert actions["beta"].help == "diversity weight beta of Eq. 10, in [0, 10]"
        assert actions["strategy"].help.startswith("ensemble strategy for the ensemble action")
