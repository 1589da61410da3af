"""Fixtures of the Ray tests: skipped without Ray; one local Ray (2 CPUs) per module at most."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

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


class RayServer:
    """``seerl serve BUNDLE --ray --replicas N`` in a subprocess; output goes to a file."""

    def __init__(self, bundle: Path, log: Path, *args: str, replicas: int = 2) -> None:
        from tests.server.conftest import free_port

        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log = log
        cmd = [sys.executable, "-m", "seerl.cli", "serve", str(bundle), "--ray"]
        cmd += ["--replicas", str(replicas), "--port", str(self.port), *args]
        self._out = log.open("wb")
        self.proc = subprocess.Popen(
            cmd, cwd=REPO, env=ray_env(), stdout=self._out, stderr=subprocess.STDOUT
        )
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited {self.proc.returncode}: {self.output()[-3000:]}")
            try:
                if httpx.get(f"{self.url}/readyz", timeout=2).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.5)
        self.stop()
        raise RuntimeError(f"not ready in {START_TIMEOUT_S} s: {self.output()[-3000:]}")

    def output(self) -> str:
        if not self._out.closed:
            self._out.flush()
        return self.log.read_text(errors="replace")

    def replica_pids(self) -> set[str]:
        """Replica processes that logged a request (Ray prefixes their lines with the pid)."""
        return set(re.findall(r"ServeReplica:seerl:SeerlServer pid=(\d+)", self.output()))

    def stop(self, timeout: float = 60) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        self._out.close()
        return self.proc.returncode
