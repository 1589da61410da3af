"""Against a real `seerl serve` process on 127.0.0.1 (see conftest.serve)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv

from clients.client import SeerlClient, SeerlError, SeerlUnavailable
from clients.envs import make_checked_env
from clients.local import LocalEnsemble
from clients.remote import BundlePolicy, RemotePolicy
from seerl.cli import main
from tests.servers import free_port


@pytest.mark.parametrize(("case", "transport"), [("pendulum", "ws"), ("cartpole", "http")])
def test_evaluate_server_matches_evaluate_bundle(
    env_bundles, serve, tmp_path: Path, case: str, transport: str
) -> None:
    url = serve(env_bundles[case])
    common = ["--episodes", "2", "--seed", "3", "--n-envs", "2", "--quiet"]
    if case == "pendulum":  # 200-step episodes: fewer rows and shorter episodes keep it quick
        common += ["--strategies", "average,density,elimination", "--max-episode-steps", "120"]
    server_args = ["--server", url, "--transport", transport, "--json", str(tmp_path / "s.json")]
    assert main(["evaluate", *server_args, *common]) == 0
    bundle_args = ["--bundle", str(env_bundles[case]), *common, "--json", str(tmp_path / "b.json")]
    assert main(["evaluate", *bundle_args]) == 0
    served = {r["name"]: r for r in json.loads((tmp_path / "s.json").read_text())["results"]}
    local = {r["name"]: r for r in json.loads((tmp_path / "b.json").read_text())["results"]}
    # /info lists only the loaded (selected) members, so the last-snapshot row is local-only.
    assert set(served) == set(local) - {"last snapshot (4)"}
    assert {"member 2", "member 3", "member 4"} <= set(served)
    for name, row in served.items():
        np.testing.assert_allclose(row["returns"], local[name]["returns"], rtol=1e-4, err_msg=name)
        assert row["lengths"] == local[name]["lengths"]
        np.testing.assert_allclose(row["agreements"], local[name]["agreements"], atol=1e-4)


def test_sb3_evaluate_policy_with_remote_policy(env_bundles, serve) -> None:
    url = serve(env_bundles["pendulum"])

    def episodes(policy) -> tuple[list[float], list[int]]:
        env = DummyVecEnv([lambda: make_checked_env(policy.info)])
        env.seed(7)  # the same starts for the served and the in-process ensemble
        return evaluate_policy(policy, env, n_eval_episodes=2, return_episode_rewards=True)

    with RemotePolicy(url, strategy="density", codec="msgpack") as policy:
        mean, std = evaluate_policy(policy, make_checked_env(policy.info), n_eval_episodes=1)
        remote_returns, remote_lengths = episodes(policy)
    local_returns, local_lengths = episodes(
        BundlePolicy(env_bundles["pendulum"], strategy="density")
    )
    assert np.isfinite(mean) and std == 0.0 and remote_lengths == local_lengths == [200, 200]
    np.testing.assert_allclose(remote_returns, local_returns, rtol=1e-4)


def test_atari_episode_over_msgpack_with_rebuilt_wrappers(env_bundles, serve) -> None:
    url = serve(env_bundles["pong"])
    local = LocalEnsemble(env_bundles["pong"])
    with SeerlClient(url, codec="msgpack") as client:
        env = make_checked_env(client.info())
        obs, _ = env.reset(seed=0)
        assert obs.shape == (4, 84, 84) and obs.dtype == np.uint8
        total, steps = 0.0, 0
        with client.session() as session:  # WebSocket: one connection for the episode
            while steps < 150:
                result = session.act(obs, seed=steps, return_members=True)
                want = local.act(obs, seed=steps, return_members=True)
                assert int(result.action) == int(want.action) and result.agreement == want.agreement
                np.testing.assert_array_equal(result.member_actions, want.member_actions)
                obs, reward, terminated, truncated, _ = env.step(int(result.action))
                total, steps = total + float(reward), steps + 1
                if terminated or truncated:
                    break
        http = client.act_batch(np.stack([obs, obs]), strategy="soft_vote")
        assert http.actions.shape == (2,) and http.strategy == "soft_vote"
    env.close()
    assert steps == 150 and np.isfinite(total)


def test_server_errors_reach_the_caller(env_bundles, serve) -> None:
    url = serve(env_bundles["cartpole"])
    with SeerlClient(url, codec="msgpack") as client:
        with pytest.raises(SeerlError) as err:
            client.act(np.zeros(3, np.float32))
        assert err.value.status == 422 and "(4,)" in err.value.message
        with pytest.raises(SeerlError, match="average") as err:
            client.act(np.zeros(4, np.float32), strategy="average")
        with client.session() as session:
            with pytest.raises(SeerlError, match="unknown members"):
                session.act(np.zeros(4, np.float32), members=[0])
            assert session.act(np.zeros(4, np.float32)).members == [2, 3, 4]  # still open
        assert client.healthz() and client.readyz()


def test_act_given_a_batch_points_to_act_batch(env_bundles, serve) -> None:
    url = serve(env_bundles["cartpole"])
    batch = np.zeros((5, 4), np.float32)
    with SeerlClient(url, codec="msgpack") as client:
        with pytest.raises(SeerlError) as err:
            client.act(batch)
        assert err.value.status == 422
        assert "this is a batch of 5 observations" in err.value.message
        assert "act_batch" in err.value.message
        with client.session() as session, pytest.raises(SeerlError, match="act_batch"):
            session.act(batch)
        assert client.act_batch(batch).actions.shape == (5,)  # what the hint points to


def test_unreachable_server_is_exit_2(capsys) -> None:
    url = f"http://127.0.0.1:{free_port()}"
    assert main(["evaluate", "--server", url, "--episodes", "1", "--quiet"]) == 2
    assert f"server {url} unavailable" in capsys.readouterr().err
    with pytest.raises(SeerlUnavailable):
        SeerlClient(url, retries=0).info()


@pytest.mark.parametrize(
    ("case", "script", "extra"),
    [("pendulum", "mujoco_loop.py", []), ("pong", "atari_loop.py", ["--max-steps", "40"])],
)
def test_example_loops_run_against_the_server(env_bundles, serve, case, script, extra) -> None:
    url = serve(env_bundles[case])
    path = Path(__file__).resolve().parents[2] / "clients" / "examples" / script
    done = subprocess.run(
        [sys.executable, str(path), "--url", url, "--episodes", "1", *extra],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=path.parents[2],
        env={**os.environ, "PYTHONPATH": str(path.parents[2])},
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert "episode 0:" in done.stdout


@pytest.mark.parametrize("codec", ["json", "msgpack"])
def test_async_websocket_session_matches_http(env_bundles, serve, codec) -> None:
    import asyncio

    from clients.client import AsyncSeerlClient

    url = serve(env_bundles["pendulum"])
    obs = np.random.default_rng(0).normal(size=(20, 3)).astype(np.float32)

    async def episode() -> tuple[list, list]:
        async with AsyncSeerlClient(url, codec=codec) as client:
            http = [(await client.act(o, strategy="binning")).action for o in obs]
            async with client.session() as ws:
                stream = [(await ws.act(o, strategy="binning")).action for o in obs]
                with pytest.raises(SeerlError, match="strategy"):
                    await ws.act(obs[0], strategy="majority_vote")
                batch = await ws.act_batch(obs, strategy="binning")  # still open after an error
        # a batch is one matmul: equal to the single answers up to float rounding
        np.testing.assert_allclose(batch.actions, np.stack(http), atol=1e-5)
        return http, stream

    http, stream = asyncio.run(episode())
    np.testing.assert_array_equal(np.stack(http), np.stack(stream))


@pytest.mark.parametrize(
    ("script", "case", "extra", "message"),
    [
        ("mujoco_loop.py", None, [], "unavailable for /info"),  # no server at all
        ("atari_loop.py", "cartpole", ["--strategy", "average"], "422"),  # refused by the server
    ],
)
def test_example_errors_are_one_line(env_bundles, serve, script, case, extra, message) -> None:
    url = serve(env_bundles[case]) if case else f"http://127.0.0.1:{free_port()}"
    path = Path(__file__).resolve().parents[2] / "clients" / "examples" / script
    done = subprocess.run(
        [sys.executable, str(path), "--url", url, "--episodes", "1", *extra],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=path.parents[2],
        env={**os.environ, "PYTHONPATH": str(path.parents[2])},
    )
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert lines[0].startswith(f"{script}: error: ") and message in lines[0]


def test_video_against_a_server(env_bundles, serve, tmp_path: Path) -> None:
    url = serve(env_bundles["pendulum"])
    videos, doc_path = tmp_path / "videos", tmp_path / "eval.json"
    args = ["--server", url, "--episodes", "1", "--no-references", "--strategies", "density"]
    args += ["--max-episode-steps", "30", "--video", str(videos), "--json", str(doc_path)]
    assert main(["evaluate", *args, "--quiet"]) == 0
    doc = json.loads(doc_path.read_text())
    (video,) = doc["videos"]
    assert Path(video["path"]) == videos / "density-episode-0.mp4"
    assert Path(video["path"]).stat().st_size > 0
    assert video["return"] == pytest.approx(doc["results"][0]["returns"][0], rel=1e-6)
