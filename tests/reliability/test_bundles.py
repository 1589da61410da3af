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
from tests.reliability.bad_bundles import BAD_BUNDLES, make_bad_bundle, pickle_payload
from tests.reliability.harness import REPO
from tests.reliability.scenarios import AUTH

# Refused only when the weights are parsed (after verification), i.e. in the server's lifespan.
REFUSED_AT_LOAD = {"wrong_shapes"}
# No bundle there at all (no manifest.json): a reload answers 404, the others 422.
NOT_A_BUNDLE = {"missing_manifest"}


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
    act = httpx.post(f"{server.url}/act", json={"observation": [0.1, 0.2, 0.3]})
    assert act.status_code == 200 and act.json()["bundle"] == before
    with pytest.raises(BundleError) as refused:
        load_bundle(path, "all")
    assert reason in str(refused.value)
    assert not marker.exists(), "loading the bundle executed pickled code"


@pytest.mark.parametrize(
    "bad", sorted(set(BAD_BUNDLES) - REFUSED_AT_LOAD), indirect=True
)  # fmt: skip
def test_refused_by_seerl_serve_at_start(bad, capsys):
    path, reason, marker = bad
    with mock.patch.dict(os.environ):  # `seerl serve` exports its flags as SEERL_*
        code = main(["serve", str(path), "--port", "1"])
    err = capsys.readouterr().err
    assert code == 2 and "cannot serve" in err and reason in err, err
    assert not marker.exists()


@pytest.mark.parametrize("bad", ["pickle_as_weights", "wrong_shapes"], indirect=True)
def test_a_real_seerl_serve_process_refuses_at_start(bad):
    """The whole process: exit status non-zero, the reason in its output, no code executed."""
    path, reason, marker = bad
    env = {k: v for k, v in os.environ.items() if not k.startswith("SEERL_")}
    result = subprocess.run(
        [sys.executable, "-m", "seerl.cli", "serve", str(path), "--port", "1"],
        cwd=REPO,
        env={**env, "PYTHONPATH": str(REPO)},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode != 0 and reason in result.stderr + result.stdout, result.stderr
    assert not marker.exists()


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
