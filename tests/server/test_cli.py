"""``seerl serve``: flags, clear errors before uvicorn starts."""

from __future__ import annotations

import pytest

from seerl.cli import main
from server.cli import _environment, build_parser


def test_no_bundle_and_no_embedded_bundle_is_a_clear_error(capsys, monkeypatch):
    monkeypatch.setattr("seerl.embedded.EMBEDDED_DIR", __import__("pathlib").Path("/nonexistent"))
    assert main(["serve"]) == 2
    err = capsys.readouterr().err
    assert "no embedded bundle" in err and "BUNDLE_DIR" in err


def test_a_directory_that_is_not_a_bundle(capsys, tmp_path):
    assert main(["serve", str(tmp_path)]) == 2
    assert "manifest.json: missing" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--replicas", "2"], "only apply with --ray"),
        (["--address", "auto"], "only apply with --ray"),
        (["--ray", "--workers", "2"], "with --ray use --replicas"),
        (["--ray", "--token", "t"], "without /admin/reload"),
    ],
)
def test_ray_flags_are_checked_before_ray_starts(capsys, bundles, flags, message):
    # Ray itself is tested in tests/ray (marker `ray`); these fail before it is imported.
    assert main(["serve", str(bundles["squashed_gaussian"]), *flags]) == 2
    assert message in capsys.readouterr().err


def test_flags_become_environment():
    args = build_parser("serve").parse_args(
        [
            "/b",
            "--port",
            "9000",
            "--members",
            "all",
            "--token",
            "t",
            "--batching",
            "off",
            "--no-access-log",
        ]
    )
    env = _environment(args)
    assert env == {
        "SEERL_BUNDLE": "/b",
        "SEERL_PORT": "9000",
        "SEERL_MEMBERS": "all",
        "SEERL_TOKEN": "t",
        "SEERL_BATCHING": "False",
        "SEERL_ACCESS_LOG": "False",
    }


def test_settings_read_the_environment(monkeypatch):
    from server.settings import ServerSettings

    monkeypatch.setenv("SEERL_PORT", "9001")
    monkeypatch.setenv("SEERL_BATCHING", "False")
    monkeypatch.setenv("SEERL_TOKEN", "")
    s = ServerSettings()
    assert s.port == 9001 and s.batching is False and s.token_bytes() is None
    assert s.host == "127.0.0.1" and s.max_body_bytes == 4 * 1024 * 1024


def test_help_lists_the_flags(capsys):
    with pytest.raises(SystemExit):
        main(["serve", "--help"])
    out = capsys.readouterr().out
    for flag in (
        "--host",
        "--port",
        "--strategy",
        "--members",
        "--token",
        "--api-key",
        "--workers",
        "--ray",
    ):
        assert flag in out


def test_a_missing_path_says_it_does_not_exist(capsys, tmp_path):
    assert main(["serve", str(tmp_path / "nope")]) == 2
    assert f"BUNDLE_DIR {tmp_path / 'nope'} does not exist" in capsys.readouterr().err


def test_a_run_directory_without_a_bundle_says_how_to_write_one(capsys, tmp_path):
    run = tmp_path / "run"
    (run / "snapshots").mkdir(parents=True)
    (run / "config.json").write_text("{}")
    assert main(["serve", str(run)]) == 2
    err = capsys.readouterr().err
    assert "is a run directory without a bundle" in err and f"seerl select {run}" in err


def test_a_run_directory_serves_its_bundle(bundles, tmp_path):
    """`seerl serve RUN_DIR` (what `seerl train --out` wrote) serves RUN_DIR/bundle, saying so."""
    import json
    import shutil

    import httpx

    from tests.server.conftest import LiveServer

    run = tmp_path / "run"
    (run / "snapshots").mkdir(parents=True)
    (run / "config.json").write_text("{}")
    shutil.copytree(bundles["categorical"], run / "bundle")
    bundle_id = json.loads((run / "bundle" / "manifest.json").read_text())["bundle_id"]
    server = LiveServer(run)
    try:
        assert httpx.get(f"{server.url}/info", timeout=10).json()["bundle"] == bundle_id
    finally:
        server.stop()
    output = server.output()
    assert f"seerl serve: {run} is a run directory; using its bundle {run / 'bundle'}" in output


def test_a_bundle_the_server_would_refuse_is_refused_before_uvicorn_starts(capsys, bundles):
    """`seerl serve` runs the server's own load (the lifespan's and /admin/reload's): a strategy
    that does not fit is one line at start, not a failed startup inside uvicorn."""
    import os
    from unittest import mock

    path = bundles["categorical"]
    with mock.patch.dict(os.environ):
        assert main(["serve", str(path), "--strategy", "density", "--port", "1"]) == 2
    err = capsys.readouterr().err
    assert f"cannot serve {path}: strategy 'density' does not fit" in err
    assert "Traceback" not in err
