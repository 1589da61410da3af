"""The client without a server process: codecs, retries, errors, over an httpx mock transport.

The mock answers /act with LocalEnsemble (the in-process twin of the server), so these tests also
pin the request/response shapes; the real-server tests are in test_server_integration.py.
"""

from __future__ import annotations

import asyncio
import json

import httpx
import numpy as np
import pytest

from clients.client import AsyncSeerlClient, SeerlClient, SeerlError, SeerlUnavailable
from clients.local import LocalEnsemble
from seerl import wire

URL = "http://seerl.test"


@pytest.mark.parametrize(
    "array",
    [
        np.arange(4 * 84 * 84, dtype=np.uint8).reshape(4, 84, 84),
        np.linspace(-1, 1, 6, dtype=np.float32).reshape(2, 3),
        np.array([3, 1, 2], dtype=np.int64),
        np.array([1.5, 2.5], dtype=">f8"),  # big-endian goes out little-endian
    ],
)
def test_msgpack_arrays_round_trip_with_dtype_and_shape(array: np.ndarray) -> None:
    body = wire.encode({"observations": array, "seed": 3}, "msgpack")
    back = wire.decode(body, "msgpack")
    assert back["seed"] == 3
    np.testing.assert_array_equal(back["observations"], array)
    assert back["observations"].dtype == array.dtype.newbyteorder("<")
    assert back["observations"].shape == array.shape


def test_msgpack_frames_reach_the_server_as_sent() -> None:
    frame = np.random.default_rng(0).integers(0, 256, (4, 84, 84), dtype=np.uint8)
    decoded = wire.decode_object(wire.encode({"observation": frame}, "msgpack"), wire.MSGPACK)
    np.testing.assert_array_equal(decoded["observation"], frame)
    answer = wire.encode({"actions": np.array([1.0, -2.0], np.float32)}, wire.MSGPACK)
    np.testing.assert_array_equal(wire.decode(answer, "msgpack")["actions"], [1.0, -2.0])


def fake_server(
    local: LocalEnsemble, calls: list[httpx.Request], fail_first: int = 0, status: int = 503
):
    """An httpx handler answering like the server: /info, /act (JSON or msgpack), 4xx on misuse."""

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append(request)
        if len(calls) <= fail_first:
            return httpx.Response(
                status, json={"detail": "busy", "status": status}, headers={"retry-after": "0"}
            )
        if request.url.path == "/info":
            return httpx.Response(200, json=local.info())
        kind = "msgpack" if "msgpack" in request.headers.get("content-type", "") else "json"
        body = wire.decode(request.content, kind)
        key = "observations" if "observations" in body else "observation"
        opts = {
            k: body[k]
            for k in ("strategy", "members", "seed", "params", "return_members")
            if k in body
        }
        try:
            batched = local.act_batch(
                np.asarray(body[key]) if key == "observations" else np.asarray(body[key])[None],
                **opts,
            )
        except ValueError as exc:
            return httpx.Response(422, json={"detail": str(exc), "status": 422})
        payload = {
            "strategy": batched.strategy,
            "members": batched.members,
            "bundle": batched.bundle,
        }
        if key == "observations":
            payload |= {"actions": batched.actions, "agreement": batched.agreement}
        else:
            payload |= {"action": batched.actions[0], "agreement": float(batched.agreement[0])}
        if batched.member_actions is not None:
            payload["member_actions"] = (
                batched.member_actions if key == "observations" else batched.member_actions[:, 0]
            )
        content = wire.encode(payload, kind)
        return httpx.Response(200, content=content, headers={"content-type": wire.CODECS[kind]})

    return handler


@pytest.fixture
def local(env_bundles) -> LocalEnsemble:
    return LocalEnsemble(env_bundles["pendulum"])


@pytest.mark.parametrize("kind", ["json", "msgpack"])
def test_act_and_act_batch_give_the_in_process_answer(local: LocalEnsemble, kind: str) -> None:
    calls: list[httpx.Request] = []
    client = SeerlClient(URL, codec=kind, transport=httpx.MockTransport(fake_server(local, calls)))
    obs = np.array([[0.5, -0.5, 1.0], [1.0, 0.0, -3.0]], dtype=np.float32)
    batch = client.act_batch(obs, strategy="density", seed=4, return_members=True)
    want = local.act_batch(obs, strategy="density", seed=4, return_members=True)
    np.testing.assert_allclose(batch.actions, want.actions, rtol=1e-6)
    np.testing.assert_allclose(batch.agreement, want.agreement)
    assert batch.member_actions.shape == (3, 2, 1) and batch.members == [2, 3, 4]
    one = client.act(obs[0], members=[3])
    assert one.action.shape == (1,) and one.members == [3] and one.agreement == pytest.approx(1.0)
    assert calls[0].headers["content-type"] == wire.CODECS[kind]
    assert client.info()["bundle"] == local.bundle.id


def test_a_4xx_raises_the_servers_status_and_message(local: LocalEnsemble) -> None:
    client = SeerlClient(URL, transport=httpx.MockTransport(fake_server(local, [])))
    with pytest.raises(SeerlError) as err:
        client.act([0.0, 0.0, 0.0], strategy="majority_vote")
    assert err.value.status == 422 and "average" in err.value.message


def test_act_given_a_batch_points_to_act_batch(local: LocalEnsemble) -> None:
    with pytest.raises(ValueError, match=r"batch of 2 observations.*act_batch"):
        local.act(np.zeros((2, 3), np.float32))
    with pytest.raises(ValueError) as err:  # a wrong single observation gets no batch hint
        local.act(np.zeros(4, np.float32))
    assert "act_batch" not in str(err.value) and "expected (3,)" in str(err.value)


def test_an_unknown_option_is_refused_naming_the_valid_ones(local: LocalEnsemble) -> None:
    calls: list[httpx.Request] = []
    client = SeerlClient(URL, transport=httpx.MockTransport(fake_server(local, calls)))
    async_client = AsyncSeerlClient(URL, transport=httpx.MockTransport(fake_server(local, calls)))
    obs = np.zeros(3, np.float32)
    names = "'strategy', 'params', 'members', 'deterministic', 'seed', 'return_members'"
    valid = rf"\['stratgy'\]; valid: \[{names}\]"
    for act in (local.act, client.act):
        with pytest.raises(TypeError, match=valid):
            act(obs, stratgy="average")  # a misspelt option is not dropped silently
    for act_batch in (local.act_batch, client.act_batch):
        with pytest.raises(TypeError, match=valid):
            act_batch(obs[None], stratgy="average")
    with pytest.raises(TypeError, match=valid):
        asyncio.run(async_client.act(obs, stratgy="average"))
    assert calls == []  # refused before any request
    assert client.act(obs, strategy="average").strategy == "average"  # the right name still works


def test_503_is_retried_and_honours_retry_after(local: LocalEnsemble) -> None:
    calls: list[httpx.Request] = []
    transport = httpx.MockTransport(fake_server(local, calls, fail_first=2))
    client = SeerlClient(URL, transport=transport, retries=3, backoff=5.0)
    result = client.act([0.0, 1.0, 0.0])  # Retry-After: 0 beats the 5 s backoff
    assert len(calls) == 3 and result.strategy == "average"
    with pytest.raises(SeerlUnavailable, match="after 2 tries"):
        SeerlClient(
            URL, transport=httpx.MockTransport(fake_server(local, [], fail_first=9)), retries=1
        ).info()


def test_connection_errors_are_retried_then_reported() -> None:
    calls: list[httpx.Request] = []

    def refuse(request: httpx.Request) -> httpx.Response:
        calls.append(request)
        raise httpx.ConnectError("connection refused", request=request)

    client = SeerlClient(URL, transport=httpx.MockTransport(refuse), retries=2, backoff=0.001)
    with pytest.raises(SeerlUnavailable, match="ConnectError") as err:
        client.info()
    assert len(calls) == 3 and err.value.status is None
    assert client.healthz() is False and client.readyz() is False


def test_bad_arguments_are_refused_up_front() -> None:
    with pytest.raises(ValueError, match="http://"):
        SeerlClient("127.0.0.1:8000")
    with pytest.raises(ValueError, match="codec"):
        SeerlClient(URL, codec="xml")


def test_async_client(local: LocalEnsemble) -> None:
    calls: list[httpx.Request] = []
    handler = fake_server(local, calls, fail_first=1)

    async def main() -> tuple:
        transport = httpx.MockTransport(handler)
        async with AsyncSeerlClient(URL, codec="msgpack", transport=transport) as client:
            info = await client.info()
            one = await client.act(np.zeros(3, np.float32), strategy="elimination")
            batch = await client.act_batch(np.zeros((5, 3), np.float32))
            return info, one, batch

    info, one, batch = asyncio.run(main())
    assert info["bundle"] == local.bundle.id and len(calls) == 4  # one 503 retried
    assert one.strategy == "elimination" and batch.actions.shape == (5, 1)


def test_error_bodies_of_every_shape_read_as_one_line() -> None:
    from clients.client import error_message

    assert error_message({"detail": "bad shape", "status": 422}) == "bad shape"
    assert (
        error_message({"detail": [{"loc": ["body", "seed"], "msg": "not an int"}]})
        == "seed: not an int"
    )
    assert error_message(json.loads('{"error": "nope"}')) == "nope"
