"""strategy "auto" over a real uvicorn: episodes assigned to the decision's candidates, returns
reported with the feedback token, refusals, the WebSocket's session episodes, and every
acknowledged return still there after a SIGKILL."""

from __future__ import annotations

import json
import math
import os
import signal

import gymnasium as gym
import httpx
import pytest
from websockets.sync.client import connect

from seerl.arm_stats import decision_priors
from seerl.embedded import embedded_bundle
from tests.servers import ServerProcess

FEEDBACK = "feedback-secret"
AUTH = {"Authorization": f"Bearer {FEEDBACK}"}
BUNDLE = embedded_bundle("cartpole-a2c")


def _serve(state_dir, *args):
    return ServerProcess(
        BUNDLE, "--default", "auto", "--feedback-token", FEEDBACK, "--auto-state",
        str(state_dir), *args,
    )  # fmt: skip


def worst_prior_mean() -> float:
    """The default floor of auto's budget: the lowest mean the bundle's decision measured."""
    decision = json.loads((BUNDLE / "selection.json").read_text())["decision"]
    return min(prior.mean for _, prior in decision_priors(decision))


def _play(
    client: httpx.Client, episode: str, seed: int, max_steps: int = 60
) -> tuple[float, int, str]:
    """One CartPole episode (cut at max_steps) against the server; (return, length, candidate)."""
    env = gym.make("CartPole-v1")
    obs, _ = env.reset(seed=seed)
    total, steps, names = 0.0, 0, set()
    while steps < max_steps:
        steps += 1
        answer = client.post("/act", json={"observation": obs.tolist(), "episode": episode}).json()
        names.add(answer["candidate"])
        assert answer["episode"] == episode
        obs, reward, terminated, truncated, _ = env.step(answer["action"])
        total += float(reward)
        if terminated or truncated:
            break
    assert len(names) == 1, f"one candidate per episode, got {names}"
    return total, steps, names.pop()


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with _serve(tmp_path_factory.mktemp("auto-state")) as proc:
        yield proc


def test_an_episode_keeps_its_candidate_and_its_report_is_counted_once(server):
    with httpx.Client(base_url=server.url, timeout=30) as client:
        before = client.get("/info").json()["auto"]
        winner = json.loads((BUNDLE / "manifest.json").read_text())["decision"]["winner"]
        assert before["arms"][before["baseline"]]["name"] == winner["name"]
        names = {arm["name"] for arm in before["arms"]}
        ret, length, name = _play(client, "ep-count-1", seed=1)
        assert name in names
        ack = client.post("/episodes/ep-count-1", json={"return": ret, "length": length},
                          headers=AUTH)  # fmt: skip
        assert ack.status_code == 200, ack.text
        assert ack.json()["candidate"] == name and ack.json()["recorded"] is True
        again = client.post("/episodes/ep-count-1", json={"return": ret, "length": length},
                            headers=AUTH)  # fmt: skip
        assert again.status_code == 409 and "already" in again.json()["detail"]
        after = client.get("/info").json()["auto"]
        assert after["episodes"] == before["episodes"] + 1
        arm = next(a for a in after["arms"] if a["name"] == name)
        old = next(a for a in before["arms"] if a["name"] == name)
        assert arm["episodes"] == old["episodes"] + 1


def test_reports_that_cannot_be_recorded_are_refused_with_what_was_expected(server):
    with httpx.Client(base_url=server.url, timeout=30) as client:
        client.post("/act", json={"observation": [0, 0, 0, 0], "episode": "ep-bad"})
        cases = [
            ({"return": 1.0, "length": 1}, {}, 401, "Bearer"),
            ({"return": 1.0, "length": 1}, {"Authorization": "Bearer wrong"}, 403, "wrong"),
            ({"return": 1e300, "length": 1}, AUTH, 422, "within"),
            ({"return": "high", "length": 1}, AUTH, 422, "number"),
            ({"return": 1.0, "length": 0}, AUTH, 422, "length"),
            ({"return": 1.0, "length": 1, "extra": 2}, AUTH, 422, "return"),
        ]
        for body, headers, status, words in cases:
            answer = client.post("/episodes/ep-bad", json=body, headers=headers)
            assert answer.status_code == status, (body, answer.text)
            assert words in answer.json()["detail"], answer.text
        # NaN is not JSON, but a client may still write it
        raw = client.post("/episodes/ep-bad", content=b'{"return": NaN, "length": 3}',
                          headers={**AUTH, "content-type": "application/json"})  # fmt: skip
        assert raw.status_code in (400, 422), raw.text
        unknown = client.post("/episodes/never-opened", json={"return": 1.0, "length": 1},
                              headers=AUTH)  # fmt: skip
        assert unknown.status_code == 404 and "no open episode" in unknown.json()["detail"]
        bad_id = client.post("/episodes/a%20b", json={"return": 1.0, "length": 1}, headers=AUTH)
        assert bad_id.status_code == 422
        # the episode is still open: a valid report is recorded after all the refusals
        ok = client.post("/episodes/ep-bad", json={"return": 9.0, "length": 9}, headers=AUTH)
        assert ok.status_code == 200, ok.text


def test_auto_requests_that_cannot_be_served_say_what_is_expected(server):
    obs = [0.0, 0.0, 0.0, 0.0]
    with httpx.Client(base_url=server.url, timeout=30) as client:
        no_episode = client.post("/act", json={"observation": obs, "strategy": "auto"})
        assert no_episode.status_code == 422 and "episode" in no_episode.json()["detail"]
        members = client.post(
            "/act", json={"observation": obs, "strategy": "auto", "members": [1], "episode": "x1"}
        )
        assert members.status_code == 422 and "members" in members.json()["detail"]
        bad_id = client.post("/act", json={"observation": obs, "episode": "has space"})
        assert bad_id.status_code == 422 and "episode" in bad_id.json()["detail"]
        # an auto episode cannot switch to a named strategy half-way
        client.post("/act", json={"observation": obs, "episode": "ep-mix"})
        mixed = client.post(
            "/act", json={"observation": obs, "episode": "ep-mix", "strategy": "soft_vote"}
        )
        assert mixed.status_code == 409 and "auto" in mixed.json()["detail"]


def test_requests_that_name_a_strategy_are_served_as_asked_and_never_counted(server):
    obs = [0.01, 0.02, 0.03, 0.04]
    with httpx.Client(base_url=server.url, timeout=30) as client:
        before = client.get("/info").json()["auto"]
        named = client.post(
            "/act", json={"observation": obs, "strategy": "soft_vote", "episode": "ep-named"}
        ).json()
        assert named["strategy"] == "soft_vote" and "candidate" not in named
        report = client.post("/episodes/ep-named", json={"return": 500.0, "length": 500},
                             headers=AUTH)  # fmt: skip
        assert report.status_code == 404  # it never was an auto episode
        plain = client.post("/act", json={"observation": obs}).json()  # no episode: the winner
        assert plain["candidate"] == before["arms"][before["baseline"]]["name"]
        after = client.get("/info").json()["auto"]
        assert after["episodes"] == before["episodes"]
        assert after["in_flight"] == before["in_flight"]


def test_a_websocket_session_is_its_episode(server):
    ws_url = server.url.replace("http://", "ws://") + "/act/ws"
    env = gym.make("CartPole-v1")
    with connect(ws_url, additional_headers=AUTH) as ws:
        episodes = []
        for seed in (3, 4):
            obs, _ = env.reset(seed=seed)
            total, length, names, ids = 0.0, 0, set(), set()
            while length < 40:
                length += 1
                ws.send(json.dumps({"observation": obs.tolist()}))
                answer = json.loads(ws.recv())
                names.add(answer["candidate"])
                ids.add(answer["episode"])
                obs, reward, terminated, truncated, _ = env.step(answer["action"])
                total += float(reward)
                if terminated or truncated:
                    break
            assert len(names) == 1 and len(ids) == 1
            ws.send(json.dumps({"episode_end": {"return": total, "length": length}}))
            ack = json.loads(ws.recv())
            assert ack["recorded"] is True and ack["episode"] in ids, ack
            episodes.append(ack["episode"])
        assert episodes[0] != episodes[1] and episodes[0].startswith("ws-")
        ws.send(json.dumps({"episode_end": {"return": 1.0, "length": 1}}))
        assert json.loads(ws.recv())["status"] == 404  # none open after a report


def test_without_a_feedback_token_auto_is_off(tmp_path):
    with (
        ServerProcess(BUNDLE, "--auto-state", str(tmp_path)) as proc,
        httpx.Client(base_url=proc.url, timeout=30) as client,
    ):
        act = client.post(
            "/act", json={"observation": [0, 0, 0, 0], "strategy": "auto", "episode": "e"}
        )
        assert act.status_code == 422 and "--feedback-token" in act.json()["detail"]
        report = client.post("/episodes/e", json={"return": 1.0, "length": 1}, headers=AUTH)
        assert report.status_code == 403
        assert client.get("/info").json()["auto"] is None


def test_every_acknowledged_return_survives_a_sigkill(tmp_path):
    acknowledged: dict[str, float] = {}
    with _serve(tmp_path) as proc:
        with httpx.Client(base_url=proc.url, timeout=30) as client:
            for k in range(12):
                episode = f"kill-{k}"
                ret, length, _ = _play(client, episode, seed=100 + k, max_steps=15)
                answer = client.post(f"/episodes/{episode}", json={"return": ret,
                                     "length": length}, headers=AUTH)  # fmt: skip
                assert answer.status_code == 200
                acknowledged[episode] = ret
            client.post("/act", json={"observation": [0, 0, 0, 0], "episode": "open-at-kill"})
            before = client.get("/info").json()["auto"]
        os.kill(proc.proc.pid, signal.SIGKILL)  # no shutdown, no flush
        proc.proc.wait(timeout=30)
    with _serve(tmp_path, "--auto-floor", "none") as again:
        after = httpx.get(f"{again.url}/info", timeout=30).json()["auto"]
    assert after["floor"] is None and before["floor"] == worst_prior_mean()  # the default
    assert after["episodes"] == before["episodes"] == len(acknowledged)
    for old, new in zip(before["arms"], after["arms"], strict=True):
        assert old["name"] == new["name"] and old["episodes"] == new["episodes"]
        assert math.isclose(old["mean"], new["mean"], rel_tol=1e-12)
    assert after["in_flight"] == 1  # the episode open at the kill may still report


def test_stats_metrics_and_the_page_show_the_bandit(server):
    with httpx.Client(base_url=server.url, timeout=30) as client:
        ret, length, name = _play(client, "ep-shown", seed=7, max_steps=20)
        client.post("/episodes/ep-shown", json={"return": ret, "length": length}, headers=AUTH)
        info = client.get("/info").json()["auto"]
        stats = client.get("/stats").json()["auto"]
        assert [a["episodes"] for a in stats["arms"]] == [a["episodes"] for a in info["arms"]]
        served = next(a for a in stats["arms"] if a["name"] == name)
        assert served["episodes"] >= 1 and 0.0 < served["share"] <= 1.0
        metrics = client.get("/metrics").text
        line = f'seerl_auto_episodes{{candidate="{name}"}} {float(served["episodes"])}'
        assert line in metrics, metrics[-2000:]
        assert "seerl_auto_margin " in metrics
        page = client.get("/").text
        assert 'id="auto-panel"' in page
        assert "renderAuto" in client.get("/page/assets/page.js").text


def test_the_clients_report_their_episodes(server, tmp_path, capsys):
    from stable_baselines3.common.evaluation import evaluate_policy

    from clients.client import SeerlClient, SeerlError
    from clients.remote import RemotePolicy
    from seerl.cli import main

    before = httpx.get(f"{server.url}/info", timeout=30).json()["auto"]["episodes"]
    # seerl evaluate --server --report-returns: two episodes side by side, each reported
    out = tmp_path / "reported.json"
    code = main(["evaluate", "--server", server.url, "--report-returns", "--feedback-token",
                 FEEDBACK, "--episodes", "4", "--n-envs", "2", "--max-episode-steps", "25",
                 "--json", str(out)])  # fmt: skip
    assert code == 0
    document = json.loads(out.read_text())
    assert len(document["episodes"]) == 4 and all(r["reported"] for r in document["episodes"])
    assert sum(row["episodes"] for row in document["candidates"]) == 4
    assert "episodes reported to bundle" in capsys.readouterr().out
    # the SB3-style policy through its reporting wrapper, driven by SB3's own evaluate_policy
    with RemotePolicy(server.url, report_returns=True, feedback_token=FEEDBACK) as policy:
        env = policy.reporting(gym.make("CartPole-v1", max_episode_steps=30))
        mean, _ = evaluate_policy(policy, env, n_eval_episodes=3, warn=False)
        assert len(env.acknowledged) == 3 and all(a["recorded"] for a in env.acknowledged)
        assert math.isclose(mean, sum(a["return"] for a in env.acknowledged) / 3)
    # no token: a clear refusal, nothing sent
    with SeerlClient(server.url) as client, pytest.raises(SeerlError, match="feedback token"):
        client.report("anything", 1.0, 1)
    after = httpx.get(f"{server.url}/info", timeout=30).json()["auto"]["episodes"]
    assert after == before + 7


def test_a_policy_without_a_strategy_gets_the_default_answer(server):
    from clients.remote import RemotePolicy

    obs = [[0.01, -0.02, 0.03, 0.2], [0.1, 0.5, -0.1, -0.4]]
    with RemotePolicy(server.url) as policy:
        actions, _ = policy.predict(obs)
    plain = httpx.post(f"{server.url}/act", json={"observations": obs}, timeout=30).json()
    assert actions.tolist() == plain["actions"]
    assert plain["members"] == json.loads((BUNDLE / "manifest.json").read_text())[
        "default_members"]  # fmt: skip


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--token", "same", "--feedback-token", "same"], "must differ from the admin token"),
        (["--default", "auto"], "need a feedback token"),
        (["--auto-floor", "lowest"], "expected worst, none or a finite number"),
        (["--auto-floor", "inf"], "expected worst, none or a finite number"),
    ],
)
def test_serve_refuses_a_feedback_setup_that_cannot_work(args, words, capsys, monkeypatch):
    from seerl.cli import main

    for name in ("TOKEN", "FEEDBACK_TOKEN", "DEFAULT_ANSWER", "MEMBERS", "BUNDLE"):
        monkeypatch.setenv(f"SEERL_{name}", "")  # serve sets them: undone after the test
        monkeypatch.delenv(f"SEERL_{name}")
    try:
        code = main(["serve", str(BUNDLE), *args])
    except SystemExit as exc:  # argparse's refusal of a flag's value
        code = exc.code
    assert code == 2
    assert words in capsys.readouterr().err
