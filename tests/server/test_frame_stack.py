"""Server-side frame stacks on WS /act/ws: a session declares {"frame_stack": k} and sends single
frames; its actions equal those of a client that stacks the frames itself."""

from __future__ import annotations

import json
from pathlib import Path

import msgpack
import numpy as np
import pytest
import torch

from clients.client import SeerlClient, SeerlError
from seerl.arrays import array_from_map
from seerl.bundle_write import write_bundle
from seerl.envspec import make_env
from seerl.policies import MemberPolicy, PolicySpec
from seerl.spaces import BoxSpace, DiscreteSpace, space_to_json
from tests.server.conftest import pack_array, serve_in_process
from tests.servers import ServerProcess

CARTPOLE_STACK = 3
MLP = {"trunk": {"hidden": [16], "activation": "tanh"}, "head": {"type": "categorical"}}
CNN = {
    "features": {"type": "nature_cnn", "features_dim": 32},
    "image_scale": 255.0,
    "trunk": {"hidden": [], "activation": "relu"},
    "head": {"type": "categorical"},
}


def stacked_bundle(out: Path, spec: dict, obs: BoxSpace, actions: int, env: dict) -> Path:
    """Three random members acting on stacked observations ``obs``, env spec ``env``."""
    tensors = {}
    for k in range(3):
        torch.manual_seed(k)
        tensors[k] = MemberPolicy(
            PolicySpec.from_json(spec), obs, DiscreteSpace(actions)
        ).state_dict()
    manifest = {
        "env": env,
        "observation_space": space_to_json(obs),
        "action_space": space_to_json(DiscreteSpace(actions)),
        "algorithm": {"name": "test", "hyperparameters": {}},
        "policy": spec,
        "members": [
            {"index": k, "cycle": k + 1, "step": 10 * k, "weight": 1 / 3, "selected": True}
            for k in range(3)
        ],
        "default_strategy": "soft_vote",  # no ties to break at random
    }
    return write_bundle(out, manifest, tensors)


def stack_wrapper(k: int, **kwargs) -> dict:
    return {"name": "frame_stack", "kwargs": {"stack_size": k, **kwargs}}


@pytest.fixture(scope="module")
def cartpole(tmp_path_factory) -> Path:
    """CartPole-v1 behind gymnasium's FrameStackObservation(3): observations (3, 4)."""
    obs = BoxSpace(
        (CARTPOLE_STACK, 4), "float32", np.full((3, 4), -np.inf), np.full((3, 4), np.inf)
    )
    env = {"id": "CartPole-v1", "kwargs": {}, "wrappers": [stack_wrapper(CARTPOLE_STACK)]}
    return stacked_bundle(tmp_path_factory.mktemp("fs") / "cartpole", MLP, obs, 2, env)


@pytest.fixture(scope="module")
def cartpole_server(cartpole):
    with ServerProcess(cartpole) as server:
        yield server


@pytest.fixture(scope="module")
def atari_like(tmp_path_factory) -> Path:
    """(4, 84, 84) uint8 observations, 4 stacked frames padded with zeros after a reset."""
    obs = BoxSpace((4, 84, 84), "uint8", np.zeros((4, 84, 84)), np.full((4, 84, 84), 255.0))
    env = {"id": "ALE/Pong-v5", "kwargs": {}, "wrappers": [stack_wrapper(4, padding_type="zero")]}
    return stacked_bundle(tmp_path_factory.mktemp("fs") / "atari", CNN, obs, 6, env)


def test_single_frames_give_the_actions_of_a_client_that_stacks_them(cartpole, cartpole_server):
    """The bundle's own env (its spec rebuilt with gymnasium's wrapper) drives both sessions."""
    env = make_env(json.loads((cartpole / "manifest.json").read_text())["env"])
    client = SeerlClient(cartpole_server.url, codec="msgpack")
    with client, client.session() as stacking_client, client.session() as frames:
        declared = frames.frame_stack(CARTPOLE_STACK)
        assert declared["frame_stack"] == 3 and declared["frame_shape"] == [4]
        assert declared["padding"] == "reset"
        episodes, start = 0, True
        obs, _ = env.reset(seed=0)
        for _ in range(120):
            full = stacking_client.act(obs)
            single = frames.act(obs[-1], reset=start)  # the newest frame only
            assert single.action == full.action and single.agreement == full.agreement
            obs, _, terminated, truncated, _ = env.step(int(full.action))
            start = terminated or truncated
            if start:
                episodes += 1
                obs, _ = env.reset()
        assert episodes >= 2  # resets were exercised
        # turned off, the session takes whole observations again
        assert frames.frame_stack(None)["frame_stack"] is None
        assert frames.act(obs).action == stacking_client.act(obs).action
    env.close()


def _hook(obj):
    return array_from_map(obj) if obj.get("__ndarray__") is True else obj


def test_image_frames_are_stacked_with_zero_padding_and_shrink_each_message(atari_like):
    rng = np.random.default_rng(3)
    frames = rng.integers(0, 256, size=(9, 84, 84), dtype=np.uint8)
    resets = {0, 5}
    with serve_in_process(atari_like) as client, client.websocket_connect("/act/ws") as ws:
        ws.send_bytes(msgpack.packb({"frame_stack": 4}))
        assert msgpack.unpackb(ws.receive_bytes())["padding"] == "zero"
        window = np.zeros((4, 84, 84), dtype=np.uint8)
        for t, frame in enumerate(frames):
            if t in resets:
                window[:] = 0
            window = np.concatenate([window[1:], frame[None]])
            body = {"observation": pack_array(frame), "reset": t in resets}
            message = msgpack.packb(body)
            whole = msgpack.packb({"observation": pack_array(window)})
            assert len(message) * 3.9 < len(whole)  # each step carries a quarter of the pixels
            ws.send_bytes(message)
            answer = msgpack.unpackb(ws.receive_bytes(), object_hook=_hook)
            expected = client.post("/act", json={"observation": window.tolist()}).json()
            assert answer["action"] == expected["action"], t
            assert answer["agreement"] == expected["agreement"]


def _send(ws, payload) -> dict:
    ws.send_text(json.dumps(payload))
    return json.loads(ws.receive_text())


@pytest.mark.parametrize(
    ("payload", "message"),
    [
        ({"frame_stack": 4}, 'stacks 3 frames: declare {"frame_stack": 3}'),
        ({"frame_stack": True}, "stacks 3 frames"),
        ({"frame_stack": "3"}, "stacks 3 frames"),
        ({"frame_stack": 3, "observation": [0, 0, 0, 0]}, "alone; got other fields"),
        ({"observation": [0, 0, 0, 0], "reset": True}, 'declared {"frame_stack": k}'),
    ],
)
def test_bad_declarations_are_refused_and_the_session_goes_on(cartpole, payload, message):
    whole = np.zeros((3, 4)).tolist()
    with serve_in_process(cartpole) as client, client.websocket_connect("/act/ws") as ws:
        reply = _send(ws, payload)
        assert reply["status"] == 422 and message in reply["detail"], reply
        assert "action" in _send(ws, {"observation": whole})  # still open, still stacking-free


def test_bad_frames_are_refused_without_entering_the_stack(cartpole):
    with serve_in_process(cartpole) as client, client.websocket_connect("/act/ws") as ws:
        assert _send(ws, {"frame_stack": 3})["frame_stack"] == 3
        first = _send(ws, {"observation": [0.1, 0.2, 0.3, 0.4], "reset": True})
        for payload, message in (
            ({"observation": [0.0, 0.0, 0.0]}, "one frame of shape (4,)"),
            ({"observation": np.zeros((3, 4)).tolist()}, "one frame of shape (4,)"),
            ({"observations": [[0.0] * 4]}, "per message"),
            ({"observation": [True, False, True, False]}, "true/false"),
            ({"observation": [0.0, float("nan"), 0.0, 0.0]}, "must be finite"),
            ({"observation": [0.0, 1e39, 0.0, 0.0]}, "finite"),
            ({"observation": [0.0] * 4, "reset": "yes"}, "reset must be true or false"),
        ):
            ws.send_text(json.dumps(payload, allow_nan=True))
            reply = json.loads(ws.receive_text())
            assert reply["status"] in (400, 422) and message in reply["detail"], (payload, reply)
        # the refused frames left the stack as it was: the same frame again is the same answer
        # as after a reset with it (all three slots hold it)
        again = _send(ws, {"observation": [0.1, 0.2, 0.3, 0.4]})
        assert again["action"] == first["action"]


def test_a_bundle_without_a_frame_stack_refuses_the_declaration(bundles):
    with (
        serve_in_process(bundles["categorical"]) as client,
        client.websocket_connect("/act/ws") as ws,
    ):
        reply = _send(ws, {"frame_stack": 4})
        assert reply["status"] == 422 and "stacks no frames" in reply["detail"]


def test_the_client_raises_a_refused_declaration(cartpole_server):
    client = SeerlClient(cartpole_server.url)
    refused = pytest.raises(SeerlError, match="422: frame_stack must match")
    with client, client.session() as ws, refused:
        ws.frame_stack(2)
