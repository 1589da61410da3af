"""Fixtures of the client tests: env bundles with random weights, and real servers on 127.0.0.1."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from tests.clients.bundles import make_env_bundle
from tests.servers import ServerProcess

READY_TIMEOUT_S = 90.0


@pytest.fixture(scope="session")
def env_bundles(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One bundle per env case of tests/clients/bundles.py (5 members, 2..4 selected)."""
    root = tmp_path_factory.mktemp("env-bundles")
    return {
        case: make_env_bundle(root / case, case, weight_scale=3.0 if case == "pendulum" else 1.0)
        for case in ("pendulum", "cartpole", "pong")
    }


@pytest.fixture(scope="session")
def serve(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Callable[[Path], str]]:
    """serve(bundle) -> URL of a real server process on 127.0.0.1 (one per bundle, reused)."""
    logs = tmp_path_factory.mktemp("server-logs")
    running: dict[Path, ServerProcess] = {}

    def start(bundle: Path) -> str:
        if bundle not in running:
            running[bundle] = ServerProcess(bundle, log_dir=logs, ready_timeout_s=READY_TIMEOUT_S)
        return running[bundle].url

    yield start
    for server in running.values():
        server.stop()
