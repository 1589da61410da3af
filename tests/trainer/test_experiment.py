"""``seerl experiment``'s grid file and summary (no training here; tests/ray runs a grid)."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import pytest

from seerl.cli import main
from trainer.experiments.grid import METHODS, RunSpec, load_grid, only_envs
from trainer.experiments.runner import markdown_table, summarize

REPO = Path(__file__).resolve().parents[2]
GRID = REPO / "experiments" / "grids" / "tiny.toml"
BASE = 'envs = ["CartPole-v1"]\nalgos = ["ppo"]\nseeds = [0, 1]\nmethods = ["seerl"]\n'


def test_the_shipped_grid_expands_to_every_cell():
    grid = load_grid(GRID)
    assert len(grid.runs) == 4 and len({r.name for r in grid.runs}) == 4
    seerl = next(r for r in grid.runs if r.method == "seerl")
    assert seerl.settings == {"n_steps": 256, "batch_size": 64} and seerl.episodes == 3


@pytest.mark.parametrize("method", sorted(METHODS))
def test_methods_map_onto_train_requests(method):
    spec = RunSpec("CartPole-v1", "ppo", method, 0, 1000, cycles=4, members=2, algos="a2c:3")
    request = spec.train_request()
    assert request.baseline == METHODS[method].baseline
    expected = {"plain": (1, 1), "b2": (None, 2)}.get(method, (4, 2))  # b2: M from its mix
    assert (request.cycles, request.members) == expected
    assert request.algos == ("a2c:3" if method == "b2" else None)
    assert request.progress_bar is False


def test_the_papers_protocol_keeps_to_the_budget_whatever_train_says(tmp_path):
    """seerl-paper: the QP selects, nothing is measured or decided, beside a seerl run of the
    same [train] that keeps the shipped defaults; both train the same SEERL schedule."""
    path = tmp_path / "grid.toml"
    path.write_text(
        BASE.replace('"seerl"', '"seerl", "seerl-paper"')
        + "[train]\ntimesteps = 1000\neval_episodes = 4\ndecide_episodes = 6\n"
    )
    runs = {r.method: r for r in load_grid(path).runs if r.seed == 0}
    paper = asdict(runs["seerl-paper"].train_request())
    shipped = asdict(runs["seerl"].train_request())
    assert (paper["selector"], paper["eval_episodes"], paper["decide_episodes"]) == ("qp", 0, 0)
    assert paper["confirm_episodes"] == 0
    assert (shipped["selector"], shipped["eval_episodes"], shipped["decide_episodes"]) == (
        "eval-return", 4, 6)  # fmt: skip
    same = {k: v for k, v in paper.items() if k not in METHODS["seerl-paper"].protocol}
    assert same == {k: v for k, v in shipped.items() if k in same}
    assert runs["seerl-paper"].name.endswith("__seerl-paper__seed0")


B2 = BASE.replace('"seerl"', '"seerl", "b2"')


def test_b2_is_one_cell_per_env_and_seed_with_its_mix(tmp_path):
    path = tmp_path / "grid.toml"
    path.write_text(
        B2 + '[train]\ntimesteps = 900\nalgos = "a2c:2,acer:1"\n'
        "[settings]\nreservoir_size = 64\n[algo_settings.acer]\nreplay_start = 100\n"
    )
    runs = load_grid(path).runs
    b2 = [r for r in runs if r.method == "b2"]
    assert [r.name for r in b2] == [
        "CartPole-v1__mixed__b2__seed0",
        "CartPole-v1__mixed__b2__seed1",
    ]
    assert b2[0].algos == "a2c:2,acer:1"
    assert b2[0].settings == {"reservoir_size": 64, "acer": {"replay_start": 100}}
    assert len(runs) == 4  # 2 seerl (ppo) + 2 b2
    only = tmp_path / "only.toml"
    only.write_text(
        'envs = ["CartPole-v1"]\nseeds = [0]\nmethods = ["b2"]\n'
        '[train]\ntimesteps = 900\nalgos = "a2c:1,acktr:1"\n'
    )
    assert [r.algo for r in load_grid(only).runs] == ["mixed"]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (B2 + "[train]\ntimesteps = 10\n", "method b2 needs its mix"),
        (BASE + '[train]\ntimesteps = 10\nalgos = "a2c:1"\n', "does not run"),
        (B2 + '[train]\ntimesteps = 10\nalgos = "a2c:0"\n', "must be >= 1"),
        (
            B2 + '[train]\ntimesteps = 10\nalgos = "a2c:1"\n[algo_settings.sac]\ntau = 1\n',
            "not in the grid",
        ),
    ],
)
def test_bad_b2_grids_fail_with_a_message(tmp_path, text, message):
    path = tmp_path / "grid.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        load_grid(path)


def test_methods_name_registered_baselines():
    from trainer.training.baselines import trained

    assert {m.baseline for m in METHODS.values()} <= set(trained())
    assert METHODS["b3"].baseline == "random-perturbation"  # the paper's B3: constant rate
    assert METHODS["b3-cyclic"].baseline == "cyclic-gradient-noise"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (BASE.replace('"ppo"', '"nope"') + "[train]\ntimesteps = 10\n", "unknown algorithm"),
        (BASE.replace('"seerl"', '"b9"') + "[train]\ntimesteps = 10\n", "unknown method"),
        (BASE, "needs timesteps"),
        (BASE + "[train]\ntimesteps = 10\nepochs = 3\n", "unknown [train] keys"),
        (BASE + "colour = 1\n[train]\ntimesteps = 10\n", "unknown keys"),
        (BASE.replace("[0, 1]", "[]") + "[train]\ntimesteps = 10\n", "non-empty list"),
        (BASE + "[train]\ntimesteps = 10\n[algo_settings.sac]\ntau = 1\n", "not in the grid"),
        ("envs = [", "not valid TOML"),
    ],
)
def test_bad_grids_fail_with_a_message(tmp_path, text, message):
    path = tmp_path / "grid.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        load_grid(path)


def test_a_grid_that_cannot_train_fails_before_any_run(tmp_path, capsys):
    path = tmp_path / "grid.toml"
    path.write_text(BASE + "[train]\ntimesteps = 100\ncycles = 2\n")  # PPO's rollout > a cycle
    assert main(["experiment", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "rollout" in capsys.readouterr().err
    assert not any((tmp_path / "out").glob("*__*"))


def test_env_picks_one_envs_runs_of_a_grid(tmp_path, capsys):
    path = tmp_path / "grid.toml"
    path.write_text(
        BASE.replace('["CartPole-v1"]', '["CartPole-v1", "Acrobot-v1"]')
        + "[train]\ntimesteps = 100\n"
    )
    grid = load_grid(path)
    picked = only_envs(grid, ["Acrobot-v1"])
    assert [r.name for r in picked.runs] == [r.name for r in grid.runs if r.env_id == "Acrobot-v1"]
    assert len(picked.runs) == 2
    with pytest.raises(ValueError, match="'Pong-v5' is not in the grid"):
        only_envs(grid, ["Pong-v5"])
    assert main(["experiment", str(path), "--env", "Pong-v5", "--out", str(tmp_path / "o")]) == 2
    assert "CartPole-v1" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_summary_is_mean_and_sample_std_over_seeds():
    def result(method: str, seed: int, mean: float) -> dict:
        spec = RunSpec("CartPole-v1", "ppo", method, seed, 100, episodes=2)
        return {"spec": spec.__dict__, "mean_return": mean}

    rows = summarize([result("seerl", 0, 10.0), result("seerl", 1, 20.0), result("plain", 0, 5.0)])
    assert [(r["method"], r["mean_return"]) for r in rows] == [("plain", 5.0), ("seerl", 15.0)]
    assert rows[1]["std_return"] == pytest.approx(7.0710678) and rows[0]["std_return"] == 0.0
    assert "| CartPole-v1 | ppo | seerl | 2 | 15.0 ± 7.1 |" in markdown_table(rows)


EXPERIMENT_GRIDS = sorted((REPO / "experiments").rglob("*.toml"))


@pytest.mark.parametrize("path", EXPERIMENT_GRIDS, ids=lambda p: str(p.relative_to(REPO)))
def test_every_experiment_grid_loads_and_names_itself_in_its_command(path):
    grid = load_grid(path)
    assert len({spec.name for spec in grid.runs}) == len(grid.runs)
    # the reproduce command in the header must run this very file
    relative = str(path.relative_to(REPO))
    commands = [line for line in path.read_text().splitlines() if "seerl experiment" in line]
    assert commands and all(relative in line for line in commands), commands
