"""The one way the test suites launch a real ``seerl serve``: a subprocess on 127.0.0.1 with a free
port, its output in a log file, ready once ``/readyz`` answers 200, stopped with SIGTERM then kill.

``/readyz`` (not only ``/healthz``) is awaited because it answers 200 once the bundle is loaded,
so a test's first request never meets a server that is still starting.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[1]
HOST = "127.0.0.1"
# The suite's servers run the torch forward: the onnx one (the default when the extra is
# installed) exports the stack at every load, seconds per server; tests/server/test_backend.py
# runs it against the torch one for every head.
TEST_BACKEND = "torch"


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


class ServerProcess:
    """``python -m seerl.cli serve BUNDLE ARGS`` on 127.0.0.1, started and ready on construction.

    ``env`` adds to the environment (variables of the calling shell starting with one of
    ``drop_env``, ``SEERL_*`` by default, are dropped, so a developer's settings never leak into
    a test); ``log_dir`` holds the log (a fresh temporary directory when None); ``quiet`` turns
    the access log off and logs warnings only. Usable as a context manager.
    """

    def __init__(
        self,
        bundle: Path | str,
        *args: str,
        log_dir: Path | None = None,
        env: dict[str, str] | None = None,
        ready_timeout_s: float = 60.0,
        quiet: bool = True,
        drop_env: tuple[str, ...] = ("SEERL_",),
    ) -> None:
        self.port = free_port()
        self.url = f"http://{HOST}:{self.port}"
        log_dir = Path(log_dir) if log_dir is not None else Path(tempfile.mkdtemp(prefix="serve-"))
        self.log_path = log_dir / f"serve-{self.port}.log"
        # no --host: the server's default is 127.0.0.1 (tests/reliability/test_auth.py checks it)
        cmd = [sys.executable, "-m", "seerl.cli", "serve", str(bundle), "--port", str(self.port)]
        if quiet:
            cmd += ["--no-access-log", "--log-level", "warning"]
        cmd += list(args)
        child_env = {k: v for k, v in os.environ.items() if not k.startswith(drop_env)}
        child_env["SEERL_BACKEND"] = TEST_BACKEND  # unless a test's args or env name another
        child_env["PYTHONPATH"] = str(REPO)
        child_env["PYTHONUNBUFFERED"] = "1"
        child_env.update(env or {})
        self._log = open(self.log_path, "wb")  # noqa: SIM115 (closed in stop)
        self.proc = subprocess.Popen(
            cmd, cwd=REPO, env=child_env, stdout=self._log, stderr=subprocess.STDOUT
        )
        deadline = time.monotonic() + ready_timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                self._log.close()
                raise RuntimeError(f"server exited {self.proc.returncode}: {self.output()[-2000:]}")
            with contextlib.suppress(httpx.TransportError):
                if httpx.get(f"{self.url}/readyz", timeout=1).status_code == 200:
                    return
            time.sleep(0.1)
        self.stop()
        raise RuntimeError(f"server not ready after {ready_timeout_s:g} s: {self.output()[-2000:]}")

    @property
    def pid(self) -> int:
        return self.proc.pid

    def output(self) -> str:
        """Everything the server printed so far (stdout and stderr)."""
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def stop(self, timeout_s: float = 30.0) -> int:
        """SIGTERM, then SIGKILL after ``timeout_s``; the exit status."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        self._log.close()
        return self.proc.returncode

    def __enter__(self) -> ServerProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
