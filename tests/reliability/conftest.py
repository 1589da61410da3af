"""Fixtures of the reliability suite: the bundles it serves, a log directory, a shared server."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.reliability.harness import ServeProcess
from tests.reliability.scenarios import TOKEN, reload_bundles


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("filterwarnings", "ignore:.*starlette.testclient.*")


@pytest.fixture(scope="session")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("reliability")


@pytest.fixture(scope="session")
def pair(work: Path) -> tuple[Path, Path]:
    """Two bundles on the same spaces: different weights, 3 and 2 members."""
    return reload_bundles(work / "pair")


@pytest.fixture(scope="module")
def server(pair, work) -> Iterator[ServeProcess]:
    """A real ``seerl serve`` of the first bundle, admin token set, shared by a test module."""
    process = ServeProcess(pair[0], "--token", TOKEN, log_dir=work)
    try:
        yield process
    finally:
        process.stop()
