"""Limits: body size (413, chunked too), concurrency (503 + Retry-After), graceful drain."""

from __future__ import annotations

import json
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import httpx
import pytest
import uvicorn

from server.app import create_app
from server.runtime import LoadedBundle
from server.settings import ServerSettings
from tests.server.conftest import free_port, serve_in_process

OBS = [0.1, 0.2, 0.3]


def _big_body(n_bytes: int) -> bytes:
    n = n_bytes // 20 + 1
    return json.dumps({"observations": [OBS] * n}).encode()


def test_body_over_the_limit_is_413(bundles):
    with serve_in_process(bundles["squashed_gaussian"], max_body_bytes=4096) as client:
        small = client.post(
            "/act", content=_big_body(1000), headers={"content-type": "application/json"}
        )
        assert small.status_code == 200
        r = client.post(
            "/act", content=_big_body(8000), headers={"content-type": "application/json"}
        )
        assert r.status_code == 413
        assert "limit of 4096 bytes" in r.json()["detail"]


def test_chunked_body_without_content_length_is_413(bundles):
    body = _big_body(8000)

    def chunks():
        for i in range(0, len(body), 512):
            yield body[i : i + 512]

    with serve_in_process(bundles["squashed_gaussian"], max_body_bytes=4096) as client:
        r = client.post("/act", content=chunks(), headers={"content-type": "application/json"})
        assert "content-length" not in {k.lower() for k in r.request.headers}
        assert r.status_code == 413
        ok = client.post(
            "/act",
            content=iter([b'{"observation": ', b"[0.1, 0.2, 0.3]}"]),
            headers={"content-type": "application/json"},
        )
        assert ok.status_code == 200


def test_admin_body_limit_applies_too(bundles):
    with serve_in_process(bundles["squashed_gaussian"], max_body_bytes=2048, token="t") as client:
        r = client.post(
            "/admin/reload",
            content=b'{"bundle": "' + b"x" * 5000 + b'"}',
            headers={"authorization": "Bearer t", "content-type": "application/json"},
        )
        assert r.status_code == 413


class Gate:
    """Forwards pass freely until :meth:`arm`; then each waits for :meth:`release`."""

    def __init__(self) -> None:
        self.open = threading.Event()
        self.open.set()
        self.entered = threading.Semaphore(0)
        self.armed = False

    def arm(self) -> None:
        self.armed = True
        self.open.clear()

    def release(self) -> None:
        self.open.set()


@pytest.fixture
def gate(monkeypatch):
    """Patch LoadedBundle.forward to wait at a :class:`Gate` once armed."""
    g = Gate()
    original = LoadedBundle.forward

    def slow(self, obs):
        if g.armed:
            g.entered.release()
        assert g.open.wait(30)
        return original(self, obs)

    monkeypatch.setattr(LoadedBundle, "forward", slow)
    yield g
    g.release()


@pytest.mark.parametrize("batching", [False, True])
def test_concurrency_limit_is_503_with_retry_after(bundles, gate, batching):
    with serve_in_process(
        bundles["squashed_gaussian"],
        max_concurrency=2,
        batching=batching,
        retry_after_s=3,
        inline_forward_max_elements=0,  # the gated forward must block a worker, not the loop
    ) as client:
        gate.arm()  # the warm-up forward ran in the lifespan; later ones wait
        post = lambda: client.post("/act", json={"observation": OBS})  # noqa: E731
        with ThreadPoolExecutor(2) as pool:
            first = pool.submit(post)
            assert gate.entered.acquire(timeout=10)
            second = pool.submit(post)
            deadline = time.monotonic() + 10
            while client.app.state.seerl.in_flight.act < 2 and time.monotonic() < deadline:
                time.sleep(0.01)
            busy = client.post("/act", json={"observation": OBS})
            assert busy.status_code == 503
            assert busy.headers["retry-after"] == "3"
            assert "busy" in busy.json()["detail"]
            # health, info and metrics are not limited
            assert client.get("/healthz").status_code == 200
            assert client.get("/info").status_code == 200
            gate.release()
            assert first.result(timeout=20).status_code == 200
            assert second.result(timeout=20).status_code == 200
        assert client.post("/act", json={"observation": OBS}).status_code == 200
        metrics = client.get("/metrics").text
        assert 'seerl_errors_total{route="/act",status="503"} 1.0' in metrics


def test_graceful_shutdown_drains_in_flight_requests(bundles, gate):
    port = free_port()
    app = create_app(
        ServerSettings(
            bundle=bundles["squashed_gaussian"], drain_timeout_s=20, inline_forward_max_elements=0
        )
    )
    config = uvicorn.Config(
        app, host="127.0.0.1", port=port, log_level="warning", timeout_graceful_shutdown=20
    )
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"{url}/readyz", timeout=1).status_code == 200:
                break
        except httpx.TransportError:
            time.sleep(0.05)
    gate.arm()
    with ThreadPoolExecutor(1) as pool:
        pending = pool.submit(httpx.post, f"{url}/act", json={"observation": OBS}, timeout=30)
        assert gate.entered.acquire(timeout=10)
        server.should_exit = True  # what SIGTERM does
        time.sleep(0.3)
        assert thread.is_alive()  # still draining the request
        gate.release()
        response = pending.result(timeout=30)
    assert response.status_code == 200
    assert response.json()["bundle"]
    thread.join(timeout=30)
    assert not thread.is_alive()
    assert app.state.seerl.runtime.draining
