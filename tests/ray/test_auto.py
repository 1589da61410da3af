"""strategy auto behind ``seerl serve --ray --replicas 2``: both replicas count into one state
(the episode log in the shared --auto-state directory)."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import gymnasium as gym
import httpx
import pytest

from seerl.embedded import embedded_bundle
from tests.ray.conftest import RayServer, require_ray

require_ray()

pytestmark = [pytest.mark.ray]
FEEDBACK = "ray-feedback"


def test_both_replicas_learn_from_every_report(tmp_path):
    server = RayServer(
        embedded_bundle("cartpole-a2c"), tmp_path, "--default", "auto",
        "--feedback-token", FEEDBACK, "--auto-state", str(tmp_path / "state"), replicas=2,
    )  # fmt: skip
    try:

        def episode(k: int) -> str:
            env = gym.make("CartPole-v1", max_episode_steps=12)
            obs, _ = env.reset(seed=k)
            total, length, done = 0.0, 0, False
            with httpx.Client(base_url=server.url, timeout=60) as client:
                while not done:
                    answer = client.post(
                        "/act", json={"observation": obs.tolist(), "episode": f"ray-{k}"}
                    )
                    assert answer.status_code == 200, answer.text
                    obs, reward, terminated, truncated, _ = env.step(answer.json()["action"])
                    total, length = total + float(reward), length + 1
                    done = terminated or truncated
                ack = client.post(f"/episodes/ray-{k}", json={"return": total, "length": length},
                                  headers={"Authorization": f"Bearer {FEEDBACK}"})  # fmt: skip
                assert ack.status_code == 200, ack.text
                return ack.json()["candidate"]

        with ThreadPoolExecutor(4) as pool:
            candidates = list(pool.map(episode, range(16)))
        assert len(server.replica_pids()) == 2, server.output()[-3000:]
        # whichever replica answers, it has applied all 16 reports
        seen = set()
        for _ in range(12):
            auto = httpx.get(f"{server.url}/info", timeout=60).json()["auto"]
            seen.add(auto["episodes"])
            counts = {a["name"]: a["episodes"] for a in auto["arms"]}
            assert sum(counts.values()) == 16
            for name in set(candidates):
                assert counts[name] == candidates.count(name)
        assert seen == {16}
    finally:
        server.stop()
