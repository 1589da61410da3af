"""Hostile bundles are refused with a named reason, at ``seerl serve`` start and on
/admin/reload (the old bundle keeps serving); loading never executes code."""

from __future__ import annotations

import ast
import os
import pickle
import subprocess
import sys
from pathlib import Path
from unittest import mock

import httpx
import pytest

from seerl.bundle import BundleError, load_bundle
from seerl.cli import main
from seerl.embedded import embedded_bundle
from tests.reliability.bad_bundles import BAD_BUNDLES, make_bad_bundle, pickle_payload
from tests.reliability.harness import REPO
from tests.reliability.scenarios import AUTH, hostile_reload_scenario

# No bundle there at all (no manifest.json): a reload answers 404, the others 422.
NOT_A_BUNDLE = {"missing_manifest"}
# The hand-made bundles of the first report, each from the shipped cartpole-a2c, with the text
# their refusal must contain; before, the last four were served, or failed with a traceback.
CARTPOLE_ROWS = {
    "etc_passwd": "must be relative paths inside the bundle",
    "symlink_escape": "symlinks are not allowed",
    "huge_header": "its header claims 1099511627776 bytes",
    "wrong_shapes": "member-1.safetensors: tensor 'trunk.0.weight' has shape (65, 5)",
    "nan_weights": "member-1.safetensors: tensor",
    "deep_manifest": "manifest.json: nested deeper than 64 levels",
    "huge_width": "member-1.safetensors: the policy spec needs 690,000,194 parameters",
}


@pytest.fixture
def bad(pair, tmp_path, request) -> tuple[Path, str, Path]:
    marker = tmp_path / "code-ran"
    path, reason = make_bad_bundle(pair[0], tmp_path / "bundle", request.param, marker)
    return path, reason, marker


@pytest.mark.parametrize("bad", sorted(BAD_BUNDLES), indirect=True)
def test_refused_by_reload_and_by_the_loader(bad, server, request):
    path, reason, marker = bad
    status = 404 if request.node.callspec.params["bad"] in NOT_A_BUNDLE else 422
    before = httpx.get(f"{server.url}/readyz").json()["bundle"]
    r = httpx.post(f"{server.url}/admin/reload", json={"bundle": str(path)}, headers=AUTH)
    assert r.status_code == status and reason in r.json()["detail"], r.text
    if status == 422:
        assert r.json()["detail"].startswith(f"bundle refused, still serving {before}: ")
    act = httpx.post(f"{server.url}/act", json={"observation": [0.1, 0.2, 0.3]})
    assert act.status_code == 200 and act.json()["bundle"] == before
    with pytest.raises(BundleError) as refused:
        load_bundle(path, "all")
    assert reason in str(refused.value)
    assert not marker.exists(), "loading the bundle executed pickled code"


@pytest.mark.parametrize("bad", sorted(BAD_BUNDLES), indirect=True)
def test_refused_by_seerl_serve_at_start(bad, capsys):
    path, reason, marker = bad
    with mock.patch.dict(os.environ):  # `seerl serve` exports its flags as SEERL_*
        code = main(["serve", str(path), "--port", "1"])
    err = capsys.readouterr().err
    assert code == 2 and f"cannot serve {path}: " in err and reason in err, err
    assert err.count("\n") == 1 and "Traceback" not in err, err  # one line
    assert not marker.exists()


def _clean_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("SEERL_")}
    return {**env, "PYTHONPATH": str(REPO)}


@pytest.mark.parametrize(
    "bad",
    ["pickle_as_weights", "wrong_shapes", "nan_weights", "deep_manifest", "huge_width"],
    indirect=True,
)
def test_a_real_seerl_serve_process_refuses_at_start(bad):
    """The whole process: exit status 2, "cannot serve BUNDLE: why" on stderr, no traceback, no
    code executed."""
    path, reason, marker = bad
    result = subprocess.run(
        [sys.executable, "-m", "seerl.cli", "serve", str(path), "--port", "1"],
        cwd=REPO,
        env=_clean_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2, result.stderr
    assert f"cannot serve {path}: " in result.stderr and reason in result.stderr, result.stderr
    assert "Traceback" not in result.stderr + result.stdout, result.stderr
    assert not marker.exists()


@pytest.mark.parametrize("bad", ["nan_weights", "wrong_shapes"], indirect=True)
def test_the_lifespan_refuses_in_one_line_too(bad):
    """The app started by uvicorn itself (no `seerl serve` check before it): the lifespan's
    refusal is one log line, not a traceback, and the process exits non-zero."""
    path, reason, _ = bad
    result = subprocess.run(
        [sys.executable, "-m", "uvicorn", "--factory", "server.app:create_app", "--port", "1"],
        cwd=REPO,
        env={**_clean_env(), "SEERL_BUNDLE": str(path)},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode != 0, result.stderr
    assert f"cannot serve {path}: " in result.stderr and reason in result.stderr, result.stderr
    assert "Application startup failed" in result.stderr  # uvicorn's own line: it did start
    assert "Traceback" not in result.stderr + result.stdout, result.stderr


@pytest.mark.parametrize("name", sorted(CARTPOLE_ROWS))
def test_the_shipped_cartpole_bundle_made_hostile_is_refused(name, tmp_path, capsys):
    path, _ = make_bad_bundle(embedded_bundle("cartpole-a2c"), tmp_path / "b", name, tmp_path / "m")
    reason = CARTPOLE_ROWS[name]
    with pytest.raises(BundleError) as refused:
        load_bundle(path)
    assert reason in str(refused.value)
    with mock.patch.dict(os.environ):
        assert main(["serve", str(path), "--port", "1"]) == 2
    assert f"cannot serve {path}: " in capsys.readouterr().err


@pytest.fixture(scope="module")
def hostile(pair, work) -> dict[str, tuple[Path, str, int]]:
    """Every bundle of bad_bundles.py, made once: name -> (path, reason, reload status)."""
    out = {}
    for name in BAD_BUNDLES:
        dest = work / "hostile" / name
        path, reason = make_bad_bundle(pair[0], dest, name, work / "hostile" / f"{name}-marker")
        out[name] = (path, reason, 404 if name in NOT_A_BUNDLE else 422)
    return out


def test_no_request_fails_while_hostile_reloads_are_refused(server, pair, hostile):
    """Each hostile bundle posted to /admin/reload twice under 8 connections of /act: every
    reload refused, every answer from the bundle serving, with its members' actions."""
    figures, problems = hostile_reload_scenario(server, pair[0], hostile, connections=8, rounds=2)
    print(figures)
    assert problems == [], problems
    assert figures["refused"] == 2 * len(hostile) and figures["failed"] == 0
    assert figures["requests"] > figures["refused"]  # the load flowed between the reloads
    assert figures["answers_checked"] == figures["requests"]


def test_the_payload_would_have_run(tmp_path):
    """The control: unpickling the payload does create the marker, so its absence means something."""
    marker = tmp_path / "ran"
    pickle.loads(pickle_payload(marker))  # that is the point: it runs
    assert marker.exists()


CODE_LOADERS = {
    ("pickle", "load"),
    ("pickle", "loads"),
    ("torch", "load"),
    ("cloudpickle", "load"),
    ("cloudpickle", "loads"),
    ("dill", "load"),
    ("joblib", "load"),
    ("marshal", "loads"),
    ("yaml", "load"),
}
CODE_MODULES = {"pickle", "cloudpickle", "dill", "joblib", "marshal", "shelve", "_pickle"}


def _code_loading(path: Path) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        where = f"{path.relative_to(REPO)}:{getattr(node, 'lineno', 0)}"
        if isinstance(node, ast.Import | ast.ImportFrom):
            names = [a.name for a in node.names] + [getattr(node, "module", None) or ""]
            found += [f"{where}: imports {n}" for n in names if n.split(".")[0] in CODE_MODULES]
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
            owner = node.func.value
            name = owner.id if isinstance(owner, ast.Name) else getattr(owner, "attr", "")
            if (name, node.func.attr) in CODE_LOADERS:
                found.append(f"{where}: calls {name}.{node.func.attr}")
            if node.func.attr == "load" and name in ("np", "numpy"):
                pickles = [k for k in node.keywords if k.arg == "allow_pickle"]
                if any(not isinstance(k.value, ast.Constant) or k.value.value for k in pickles):
                    found.append(f"{where}: np.load with allow_pickle")
    return found


def test_the_serving_path_has_no_code_executing_loader():
    files = sorted((REPO / "server").rglob("*.py")) + sorted((REPO / "seerl").rglob("*.py"))
    assert len(files) > 10
    found = [line for f in files for line in _code_loading(f)]
    assert found == [], found
    # The scanner itself finds what it looks for.
    probe = REPO / "tests" / "reliability" / "bad_bundles.py"
    assert any("imports pickle" in line for line in _code_loading(probe))
