"""WS /act/ws in-process: one connection serves a whole episode; bad messages keep it open."""

from __future__ import annotations

import json

import msgpack
import numpy as np

from seerl.arrays import array_from_map
from tests.server.conftest import core_answer, observations, pack_array


def _hook(obj):
    return array_from_map(obj) if obj.get("__ndarray__") is True else obj


def test_episode_loop_on_one_connection(clients, bundles):
    obs = observations("squashed_gaussian", 200, seed=12)
    expected, _ = core_answer(bundles["squashed_gaussian"], obs, "average")
    with clients["squashed_gaussian"].websocket_connect("/act/ws") as ws:
        for t in range(200):
            ws.send_text(json.dumps({"observation": obs[t].tolist()}))
            reply = json.loads(ws.receive_text())
            np.testing.assert_allclose(reply["action"], expected[t], rtol=1e-5, atol=1e-6)
            assert 0.0 <= reply["agreement"] <= 1.0 and reply["bundle"]


def test_binary_frames_are_msgpack(clients, bundles):
    obs = observations("cnn_categorical", 4, seed=13)
    with clients["cnn_categorical"].websocket_connect("/act/ws") as ws:
        for t in range(4):
            # vote ties draw from the seed per batch position: compare one observation at a time
            expected, _ = core_answer(bundles["cnn_categorical"], obs[t : t + 1], "majority_vote")
            ws.send_bytes(msgpack.packb({"observation": pack_array(obs[t])}, use_bin_type=True))
            reply = msgpack.unpackb(ws.receive_bytes(), object_hook=_hook)
            assert reply["action"] == int(expected[0])


def test_bad_messages_get_errors_and_the_connection_stays_open(clients):
    bad = [
        ("text", "not json", 400, "malformed"),
        ("text", json.dumps({"observation": [1, 2]}), 422, "expected (3,)"),
        (
            "text",
            json.dumps({"observation": [0, 0, 0], "strategy": "soft_vote"}),
            422,
            "choose from",
        ),
        ("text", json.dumps([1]), 400, "must be an object"),
        ("bytes", b"\xc1", 400, "malformed"),
        ("bytes", msgpack.packb({"observations": []}), 422, "empty batch"),
        ("text", json.dumps({"observation": [0, 0, 0], "members": [7]}), 422, "[2, 3, 4]"),
    ]
    with clients["squashed_gaussian"].websocket_connect("/act/ws") as ws:
        for kind, message, status, text in bad:
            if kind == "text":
                ws.send_text(message)
                reply = json.loads(ws.receive_text())
            else:
                ws.send_bytes(message)
                reply = msgpack.unpackb(ws.receive_bytes())
            assert reply["status"] == status and text in reply["detail"], reply
        ws.send_text(json.dumps({"observations": [[0, 0, 0]] * 3, "seed": 1}))
        assert len(json.loads(ws.receive_text())["actions"]) == 3


def test_oversized_message_is_refused(bundles):
    from tests.server.conftest import serve_in_process

    with serve_in_process(bundles["squashed_gaussian"], max_body_bytes=2048) as client:
        with client.websocket_connect("/act/ws") as ws:
            ws.send_text(json.dumps({"observations": [[0.1, 0.2, 0.3]] * 200}))
            reply = json.loads(ws.receive_text())
            assert reply["status"] == 413 and "2048 bytes" in reply["detail"]
            ws.send_text(json.dumps({"observation": [0, 0, 0]}))
            assert "action" in json.loads(ws.receive_text())
        metrics = client.get("/metrics").text
        assert 'seerl_requests_total{status="200",strategy="average",transport="ws"} 1.0' in metrics
