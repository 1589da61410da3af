"""In-process evaluation (`seerl evaluate --bundle`), env rebuilding, BundlePolicy, bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from stable_baselines3.common.evaluation import evaluate_policy

from clients.envs import check_spaces, make_checked_env, make_checked_vec_env
from clients.evaluate import EvalConfig, evaluate, plan_rows
from clients.local import LocalEnsemble
from clients.remote import BundlePolicy
from seerl.cli import main
from tests.clients.bundles import EARLIER_ATARI_SPEC, make_env_bundle


def test_rebuilt_atari_env_gives_the_bundles_frames(env_bundles) -> None:
    info = LocalEnsemble(env_bundles["pong"]).info()
    env = make_checked_vec_env(info, n_envs=2)
    try:
        obs, _ = env.reset(seed=[0, 1])
        assert obs.shape == (2, 4, 84, 84) and obs.dtype == np.uint8
    finally:
        env.close()


def test_a_bundle_with_the_earlier_atari_spec_loads_and_plays_a_whole_game(
    tmp_path: Path,
) -> None:
    bundle = make_env_bundle(tmp_path / "breakout", "breakout-earlier-spec")
    local = LocalEnsemble(bundle)
    assert local.info()["env"] == EARLIER_ATARI_SPEC  # served as recorded
    config = EvalConfig(
        episodes=1, strategies=["majority_vote"], references=False, seed=3, progress=False
    )
    doc = evaluate(local, config)
    (row,) = doc["results"]
    # FIRE after reset and after each lost life: the game ends well before ALE's 27,000 steps
    # (these members' greedy actions never serve the ball themselves).
    assert 0 < row["lengths"][0] < 5_000 and row["returns"][0] >= 0


def test_space_mismatch_names_both_spaces(env_bundles) -> None:
    info = LocalEnsemble(env_bundles["pendulum"]).info()
    with pytest.raises(ValueError) as err:
        make_checked_env(info, "CartPole-v1")
    message = str(err.value)
    assert "CartPole-v1" in message and "Pendulum-v1" in message
    assert "Box((4,), float32" in message and "Box((3,), float32" in message
    env = make_checked_env(info)
    info_bad = {**info, "action_space": {**info["action_space"], "low": [-1.0], "high": [1.0]}}
    with pytest.raises(ValueError, match=r"action space is Box\(\(1,\), float32, \[-2.0, 2.0\]\)"):
        check_spaces(env.observation_space, env.action_space, info_bad, "Pendulum-v1")


@pytest.mark.parametrize("case", ["pendulum", "cartpole"])
def test_bundle_policy_drives_sb3_evaluate_policy(env_bundles, case: str) -> None:
    policy = BundlePolicy(env_bundles[case])
    env = make_checked_env(policy.info)
    mean, std = evaluate_policy(policy, env, n_eval_episodes=2, deterministic=True)
    assert np.isfinite(mean) and std >= 0
    single, _ = policy.predict(env.reset(seed=0)[0])
    batch, _ = policy.predict(np.stack([env.reset(seed=s)[0] for s in range(3)]))
    assert single.shape == policy.action_space.shape and batch.shape == (3, *single.shape)


def test_every_strategy_sees_the_same_episode_starts(env_bundles) -> None:
    # One member aggregated: every strategy returns that member's action, so the rows can only
    # agree (with each other and with the member-3 reference of a full run) on the same seeds.
    local = LocalEnsemble(env_bundles["pendulum"])
    cut = {"max_episode_steps": 60, "progress": False}
    config = EvalConfig(episodes=2, members=[3], seed=11, n_envs=2, **cut)
    doc = evaluate(local, config)
    rows = {r["name"]: r for r in doc["results"]}
    strategies = ["average", "binning", "density", "elimination", "weighted_average"]
    assert set(rows) == {*strategies, "last snapshot (4)"}
    for name in strategies:
        np.testing.assert_allclose(rows[name]["returns"], rows["average"]["returns"], rtol=1e-5)
    assert doc["episode_seeds"] == [11, 12]
    assert rows["average"]["returns"][0] != rows["average"]["returns"][1]
    full = evaluate(local, EvalConfig(episodes=2, seed=11, strategies=["average"], **cut))
    member3 = next(r for r in full["results"] if r["name"] == "member 3")
    np.testing.assert_allclose(member3["returns"], rows["average"]["returns"], rtol=1e-5)
    assert rows["last snapshot (4)"]["members"] == [4]


def test_vectorised_envs_give_the_same_returns(env_bundles) -> None:
    local = LocalEnsemble(env_bundles["cartpole"])
    base = EvalConfig(episodes=5, strategies=["majority_vote"], references=False, progress=False)
    one = evaluate(local, base)
    three = evaluate(local, EvalConfig(**{**base.__dict__, "n_envs": 3}))
    assert one["results"][0]["returns"] == three["results"][0]["returns"]
    assert one["results"][0]["lengths"] == three["results"][0]["lengths"]


def test_evaluate_cli_on_a_bundle_writes_table_json_and_plot(
    env_bundles, tmp_path: Path, capsys
) -> None:
    out_json, out_png = tmp_path / "eval.json", tmp_path / "eval.png"
    code = main(
        ["evaluate", "--bundle", str(env_bundles["cartpole"]), "--episodes", "3", "--seed", "5",
         "--n-envs", "2", "--json", str(out_json), "--plot", str(out_png)]
    )  # fmt: skip
    assert code == 0
    table = capsys.readouterr().out
    assert "majority_vote" in table and "soft_vote" in table and "last snapshot (4)" in table
    doc = json.loads(out_json.read_text())
    names = [r["name"] for r in doc["results"]]
    assert names == [
        "majority_vote",
        "soft_vote",
        "member 2",
        "member 3",
        "member 4",
        "last snapshot (4)",
    ]
    assert all(len(r["returns"]) == 3 and r["actions_per_s"] > 0 for r in doc["results"])
    assert all(0.0 <= r["mean_agreement"] <= 1.0 for r in doc["results"])
    # the worst episode beside the mean, in the JSON and in each row of the table
    assert all(r["min_return"] == min(r["returns"]) for r in doc["results"])
    assert "worst" in table.splitlines()[1]
    for r in doc["results"][:2]:  # the strategy rows: their names start their lines
        line = next(line for line in table.splitlines() if line.startswith(r["name"] + " "))
        assert f"{r['min_return']:.2f}" in line
    assert out_png.stat().st_size > 5_000


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--episodes", "0"], "--episodes must be at least 1"),
        (["--episodes", "1", "--env", "NoSuchEnv-v9"], "NoSuchEnv-v9"),
        (["--episodes", "1", "--env", "CartPole-v1"], "does not fit bundle"),
        (["--episodes", "1", "--strategies", "majority_vote"], "do not fit this bundle"),
        (["--episodes", "1", "--members", "0"], "loaded members are [2, 3, 4]"),
    ],
)
def test_bad_input_is_a_clear_message_and_exit_2(env_bundles, capsys, args, message) -> None:
    code = main(["evaluate", "--bundle", str(env_bundles["pendulum"]), "--quiet", *args])
    assert code == 2
    assert message in capsys.readouterr().err


def test_a_missing_bundle_is_exit_2(tmp_path: Path, capsys) -> None:
    assert main(["evaluate", "--bundle", str(tmp_path / "nope"), "--episodes", "1"]) == 2
    assert f"{tmp_path / 'nope'} does not exist" in capsys.readouterr().err


def test_a_run_directory_evaluates_its_bundle_and_one_episode_is_singular(
    env_bundles, tmp_path: Path, capsys
) -> None:
    run = tmp_path / "run"
    (run / "snapshots").mkdir(parents=True)
    (run / "config.json").write_text("{}")
    shutil.copytree(env_bundles["cartpole"], run / "bundle")
    args = ["--episodes", "1", "--strategies", "majority_vote", "--no-references", "--quiet"]
    assert main(["evaluate", "--bundle", str(run), *args]) == 0
    out, err = capsys.readouterr()
    assert f"{run} is a run directory; using its bundle {run / 'bundle'}" in err
    title = out.splitlines()[0]
    assert title.endswith(": 1 episode per row, seed 0"), title


EMBEDDED = Path(__file__).resolve().parents[2] / "seerl" / "bundles"


def test_video_writes_one_mp4_per_strategy(tmp_path: Path, capsys) -> None:
    import imageio.v3 as iio

    videos, doc_path = tmp_path / "videos", tmp_path / "eval.json"
    args = ["--bundle", str(EMBEDDED / "cartpole-a2c"), "--episodes", "1", "--no-references"]
    args += ["--max-episode-steps", "60", "--video", str(videos), "--json", str(doc_path)]
    assert main(["evaluate", *args, "--quiet"]) == 0
    doc = json.loads(doc_path.read_text())
    strategies = [r["name"] for r in doc["results"]]
    assert strategies == ["majority_vote", "soft_vote"]
    assert sorted(p.name for p in videos.iterdir()) == [f"{s}-episode-0.mp4" for s in strategies]
    out = capsys.readouterr().out
    for row, video in zip(doc["results"], doc["videos"], strict=True):
        path = Path(video["path"])
        assert path.parent == videos and path.stat().st_size > 0
        frames = iio.imread(path, index=None)
        assert frames.ndim == 4 and frames.shape[1:] == (400, 600, 3) and len(frames) > 1
        assert frames.std() > 0  # a drawn cart, not a blank screen
        # The video replays the row's first episode: same start, same request seeds.
        assert video["return"] == row["returns"][0] and video["steps"] == row["lengths"][0]
        assert f"wrote {path} ({row['name']}: return" in out


def test_video_steps_must_be_positive(tmp_path: Path, capsys) -> None:
    args = ["--bundle", str(EMBEDDED / "cartpole-a2c"), "--episodes", "1"]
    assert main(["evaluate", *args, "--video", str(tmp_path), "--video-steps", "0"]) == 2
    assert "--video-steps must be at least 1" in capsys.readouterr().err


def test_the_skip_hint_comes_only_when_members_were_left_out() -> None:
    members = [{"index": k, "cycle": k + 1, "selected": True} for k in range(3)]
    info = {"members": members, "strategies": ["majority_vote"], "bundle_members": 3}
    config = EvalConfig(episodes=1, progress=False)
    rows, skipped = plan_rows(info, config)  # /info of a server that loaded every member
    assert skipped == [] and rows[-1].name == "last snapshot (2)"
    rows, skipped = plan_rows({**info, "bundle_members": 5}, config)  # two left out
    assert [s["name"] for s in skipped] == ["last snapshot"]
    assert "serve with --members all" in skipped[0]["reason"]
    imported = [{**m, "source": {"file": f"m{m['index']}.zip"}} for m in members]
    rows, skipped = plan_rows({**info, "members": imported, "bundle_members": 5}, config)
    assert skipped == [] and not any("last snapshot" in r.name for r in rows)
