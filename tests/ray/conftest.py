"""Fixtures of the Ray tests: skipped without Ray; one local Ray (2 CPUs) per module at most."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from tests.servers import ServerProcess

REPO = Path(__file__).resolve().parents[2]

SKIP_REASON = "Ray is not installed (pip install 'seerl[ray]'); the Ray tests need it"


def require_ray() -> None:
    """Skip the calling test module when the optional extra is missing."""
    pytest.importorskip("ray.serve", reason=SKIP_REASON)


START_TIMEOUT_S = 150  # Ray + Serve start-up is slow on a loaded 2-core machine


def ray_env() -> dict[str, str]:
    """A child environment without SEERL_* leftovers, no usage stats."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("SEERL_", "RAY_"))}
    env.update(
        PYTHONPATH=str(REPO),
        RAY_USAGE_STATS_ENABLED="0",
        RAY_DEDUP_LOGS="0",  # keep every replica's access-log line (the test counts replicas)
    )
    return env


class RayServer(ServerProcess):
    """``seerl serve BUNDLE --ray --replicas N`` in a subprocess (the suites' one launcher), its
    access log kept: the replicas' request lines tell which replica answered."""

    def __init__(self, bundle: Path, log_dir: Path, *args: str, replicas: int = 2) -> None:
        super().__init__(
            bundle,
            "--ray",
            "--replicas",
            str(replicas),
            *args,
            log_dir=log_dir,
            env={k: v for k, v in ray_env().items() if k.startswith("RAY_")},
            ready_timeout_s=START_TIMEOUT_S,
            quiet=False,
            drop_env=("SEERL_", "RAY_"),
        )

    def replica_pids(self) -> set[str]:
        """Replica processes that logged a request (Ray prefixes their lines with the pid)."""
        return set(re.findall(r"ServeReplica:seerl:SeerlServer pid=(\d+)", self.output()))

    def stop(self, timeout_s: float = 60.0) -> int:
        return super().stop(timeout_s)  # Ray stops its replicas first
