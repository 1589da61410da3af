"""The image's entrypoint (docker/entrypoint.sh, run by /bin/sh): the mounted bundle, else the
embedded one. No docker engine here: the Dockerfile is parsed, and the script is run with a
``seerl`` on PATH that prints its arguments, then once with the real one."""

from __future__ import annotations

import json
import os
import shlex
import stat
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from seerl.bundle import read_manifest
from seerl.embedded import embedded_bundle
from tests.server.conftest import REPO, free_port

ENTRYPOINT = REPO / "docker" / "entrypoint.sh"
INSTALLED = "/usr/local/bin/seerl-entrypoint"


def _instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) of the Dockerfile, continuation lines joined."""
    text = (REPO / "Dockerfile").read_text().replace("\\\n", " ")
    lines = [line.strip() for line in text.splitlines()]
    return [
        (line.split(None, 1)[0].upper(), line.split(None, 1)[1] if " " in line else "")
        for line in lines
        if line and not line.startswith("#")
    ]


def test_the_dockerfile_runs_the_entrypoint_script():
    instructions = _instructions()
    assert ("COPY", f"docker/entrypoint.sh {INSTALLED}") in instructions
    assert ("RUN", f"chmod 0755 {INSTALLED}") in instructions
    assert [json.loads(a) for i, a in instructions if i == "ENTRYPOINT"] == [[INSTALLED]]
    assert [json.loads(a) for i, a in instructions if i == "CMD"] == [[]]
    env = " ".join(a for i, a in instructions if i == "ENV")
    assert "SEERL_HOST=0.0.0.0" in env.split() and "SEERL_PORT=8000" in env.split()
    # no VOLUME: an image run without -v must not get an empty anonymous volume at /bundle
    assert all(i != "VOLUME" for i, _ in instructions)
    assert os.access(ENTRYPOINT, os.X_OK)  # git keeps the mode; the image chmods it anyway


@pytest.fixture
def fake_seerl(tmp_path: Path) -> Path:
    """A directory holding a ``seerl`` that prints its arguments, one per line."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    script = bin_dir / "seerl"
    script.write_text('#!/bin/sh\nfor a in "$@"; do echo "$a"; done\n')
    script.chmod(script.stat().st_mode | stat.S_IXUSR)
    return bin_dir


def _run(bin_dir: Path, mount: Path, *args: str, **env: str) -> subprocess.CompletedProcess:
    child_env = {"PATH": f"{bin_dir}:/usr/bin:/bin", "SEERL_BUNDLE_MOUNT": str(mount), **env}
    return subprocess.run(
        ["/bin/sh", str(ENTRYPOINT), *args],
        env=child_env,
        capture_output=True,
        text=True,
        timeout=30,
        check=True,
    )


def test_nothing_mounted_serves_the_embedded_bundle(fake_seerl, tmp_path):
    missing = _run(fake_seerl, tmp_path / "bundle")
    assert missing.stdout.split("\n")[:-1] == ["serve"]
    assert "serving the embedded default bundle" in missing.stderr
    (tmp_path / "empty").mkdir()  # `docker run -v` of an empty directory, or an old VOLUME
    empty = _run(fake_seerl, tmp_path / "empty", "--strategy", "density")
    assert empty.stdout.split("\n")[:-1] == ["serve", "--strategy", "density"]
    named = _run(fake_seerl, tmp_path / "bundle", SEERL_BUNDLE="/data/b")
    assert named.stdout.split("\n")[:-1] == ["serve"] and "serving /data/b" in named.stderr


def test_a_mounted_directory_is_served(fake_seerl, tmp_path, bundles):
    mounted = _run(fake_seerl, bundles["squashed_gaussian"], "--strategy", "density")
    assert mounted.stdout.split("\n")[:-1] == [
        "serve",
        str(bundles["squashed_gaussian"]),
        "--strategy",
        "density",
    ]
    assert mounted.stderr == ""
    # mounted but no bundle (say, the run directory): served, so `seerl serve` says what is wrong
    wrong = tmp_path / "run"
    wrong.mkdir()
    (wrong / "config.json").write_text("{}")
    assert _run(fake_seerl, wrong).stdout.split("\n")[:-1] == ["serve", str(wrong)]
    if os.geteuid() != 0:  # root reads it anyway
        wrong.chmod(0)  # a mount the image's user cannot read is not "nothing mounted"
        try:
            assert _run(fake_seerl, wrong).stdout.split("\n")[:-1] == ["serve", str(wrong)]
        finally:
            wrong.chmod(0o755)


def test_a_command_runs_as_given(fake_seerl, tmp_path):
    command = _run(fake_seerl, tmp_path / "bundle", "seerl", "evaluate", "--help")
    assert command.stdout.split("\n")[:-1] == ["evaluate", "--help"]
    shell = _run(fake_seerl, tmp_path / "bundle", "sh", "-c", "echo $SEERL_BUNDLE_MOUNT")
    assert shell.stdout.strip() == str(tmp_path / "bundle")


def _ready(url: str) -> bool:
    try:
        return httpx.get(f"{url}/readyz", timeout=1).status_code == 200
    except httpx.TransportError:
        return False


def test_the_image_command_serves_the_embedded_bundle_for_real(tmp_path):
    """The entrypoint with nothing mounted and the real ``seerl`` on PATH: a ready server."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    seerl = bin_dir / "seerl"  # the console script, run from this checkout
    seerl.write_text(f'#!/bin/sh\nexec {shlex.quote(sys.executable)} -m seerl.cli "$@"\n')
    seerl.chmod(seerl.stat().st_mode | stat.S_IXUSR)
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("SEERL_")}
    env.update(
        PATH=f"{bin_dir}:{env.get('PATH', '/usr/bin:/bin')}",
        PYTHONPATH=str(REPO),
        SEERL_BUNDLE_MOUNT=str(tmp_path / "bundle"),
        SEERL_HOST="127.0.0.1",
        SEERL_PORT=str(port),
        SEERL_ACCESS_LOG="false",
    )
    proc = subprocess.Popen(
        ["/bin/sh", str(ENTRYPOINT)],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    try:
        url = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 60  # a hang guard, as for every live server of the tests
        while not _ready(url):
            if proc.poll() is not None:
                pytest.fail(f"the server exited: {proc.stdout.read().decode()[-2000:]}")
            assert time.monotonic() < deadline, "the server did not become ready"
            time.sleep(0.1)
        info = httpx.get(f"{url}/info", timeout=10).json()
        assert info["bundle"] == read_manifest(embedded_bundle())["bundle_id"]
        assert httpx.post(f"{url}/act", json={"observation": [1.0, 0.0, 0.0]}).status_code == 200
    finally:
        proc.terminate()  # `exec` all the way: SIGTERM reaches uvicorn, which exits 0
        assert proc.wait(timeout=30) == 0
        proc.stdout.close()
