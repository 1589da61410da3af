"""Fixtures of the client tests: env bundles with random weights, and real servers on 127.0.0.1."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import pytest

from tests.clients.bundles import make_env_bundle

ROOT = Path(__file__).resolve().parents[2]
READY_TIMEOUT_S = 90.0


@pytest.fixture(scope="session")
def env_bundles(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One bundle per env case of tests/clients/bundles.py (5 members, 2..4 selected)."""
    root = tmp_path_factory.mktemp("env-bundles")
    return {
        case: make_env_bundle(root / case, case, weight_scale=3.0 if case == "pendulum" else 1.0)
        for case in ("pendulum", "cartpole", "pong")
    }


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _serve_command(bundle: Path, port: int) -> tuple[list[str], dict[str, str]]:
    """`seerl serve BUNDLE` on 127.0.0.1:port (the console script, else ``python -m seerl.cli``)."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    script = Path(sys.executable).with_name("seerl")
    base = [str(script)] if script.exists() else [sys.executable, "-m", "seerl.cli"]
    return [*base, "serve", str(bundle), "--host", "127.0.0.1", "--port", str(port)], env


def _wait_ready(url: str, process: subprocess.Popen, log: Path) -> None:
    deadline = time.monotonic() + READY_TIMEOUT_S
    while time.monotonic() < deadline:
        if process.poll() is not None:
            pytest.fail(f"server exited with {process.returncode}:\n{log.read_text()[-3000:]}")
        try:
            if httpx.get(f"{url}/readyz", timeout=1.0).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    process.kill()
    pytest.fail(f"server not ready after {READY_TIMEOUT_S} s:\n{log.read_text()[-3000:]}")


@pytest.fixture(scope="session")
def serve(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Callable[[Path], str]]:
    """serve(bundle) -> URL of a real server process on 127.0.0.1 (one per bundle, reused)."""
    logs = tmp_path_factory.mktemp("server-logs")
    running: dict[Path, tuple[str, subprocess.Popen]] = {}

    def start(bundle: Path) -> str:
        if bundle in running:
            return running[bundle][0]
        port = free_port()
        command, env = _serve_command(bundle, port)
        log = logs / f"{bundle.name}-{port}.log"
        with open(log, "wb") as out:
            process = subprocess.Popen(
                command, cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT
            )
        url = f"http://127.0.0.1:{port}"
        running[bundle] = (url, process)
        _wait_ready(url, process, log)
        return url

    yield start
    for _, process in running.values():
        process.terminate()
    for _, process in running.values():
        try:
            process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            process.kill()
