"""POST /admin/reload: atomic swap to a verified bundle, token-guarded (docs/architecture.md)."""

from __future__ import annotations

import json
import shutil

import pytest

from tests.server.conftest import TOKEN, serve_in_process

OBS = [0.1, 0.2, 0.3]
AUTH = {"authorization": f"Bearer {TOKEN}"}


def _corrupt_copy(src, dst, how: str):
    shutil.copytree(src, dst)
    if how == "weights":
        path = dst / "policies" / "member-2.safetensors"
        data = bytearray(path.read_bytes())
        data[-1] ^= 0xFF
        path.write_bytes(bytes(data))
    elif how == "version":
        manifest = json.loads((dst / "manifest.json").read_text())
        manifest["format_version"] = 99
        (dst / "manifest.json").write_text(json.dumps(manifest))
    elif how == "missing-file":
        (dst / "policies" / "member-3.safetensors").unlink()
    elif how == "manifest-json":
        (dst / "manifest.json").write_text("{not json")
    return dst


@pytest.fixture
def admin_client(bundles):
    with serve_in_process(bundles["squashed_gaussian"], token=TOKEN) as client:
        yield client


def test_reload_swaps_the_bundle(admin_client, bundles):
    before = admin_client.post("/act", json={"observation": OBS}).json()
    r = admin_client.post("/admin/reload", json={"bundle": str(bundles["other"])}, headers=AUTH)
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["previous"] == before["bundle"] and body["bundle"] != before["bundle"]
    after = admin_client.post("/act", json={"observation": OBS}).json()
    assert after["bundle"] == body["bundle"]
    assert after["action"] != before["action"]
    assert admin_client.get("/info").json()["bundle"] == body["bundle"]
    assert (
        f'seerl_bundle_info{{bundle="{body["bundle"]}"}} 1.0' in admin_client.get("/metrics").text
    )


def test_reload_to_another_action_space(admin_client, bundles):
    r = admin_client.post(
        "/admin/reload", json={"bundle": str(bundles["categorical"])}, headers=AUTH
    )
    assert r.status_code == 200, r.text
    info = admin_client.get("/info").json()
    assert info["action_space"]["type"] == "discrete"
    assert [s["name"] for s in info["strategies"]] == ["majority_vote", "soft_vote"]
    old_obs = admin_client.post("/act", json={"observation": OBS})
    assert old_obs.status_code == 422 and "(4,)" in old_obs.json()["detail"]
    ok = admin_client.post("/act", json={"observation": [0, 0, 0, 0]})
    assert ok.status_code == 200 and isinstance(ok.json()["action"], int)


@pytest.mark.parametrize("how", ["weights", "version", "missing-file", "manifest-json"])
def test_a_corrupt_bundle_is_refused_and_the_old_one_serves(admin_client, bundles, tmp_path, how):
    before = admin_client.post("/act", json={"observation": OBS}).json()
    bad = _corrupt_copy(bundles["other"], tmp_path / "bad", how)
    r = admin_client.post("/admin/reload", json={"bundle": str(bad)}, headers=AUTH)
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert "bundle refused" in detail and before["bundle"] in detail
    assert admin_client.post("/act", json={"observation": OBS}).json() == before
    assert 'seerl_reloads_total{outcome="refused"} 1.0' in admin_client.get("/metrics").text


@pytest.mark.parametrize(
    ("body", "status", "message"),
    [
        ({"bundle": "/does/not/exist"}, 404, "no bundle at '/does/not/exist'"),
        ({"bundle": "/"}, 404, "manifest.json: missing"),
        ({"bundle": "a\u0000b"}, 404, "no bundle at"),
        ({"bundle": "x" * 5000}, 404, "no bundle at"),
        ({"bundle": ""}, 422, "bundle"),
        ({}, 422, "bundle"),
        ({"bundle": 3}, 422, "bundle"),
        ({"bundle": "/tmp", "extra": 1}, 422, "extra"),
    ],
)
def test_bad_reload_bodies_are_4xx(admin_client, body, status, message):
    before = admin_client.get("/readyz").json()["bundle"]
    r = admin_client.post("/admin/reload", json=body, headers=AUTH)
    assert r.status_code == status, r.text
    assert message in r.json()["detail"]
    assert admin_client.get("/readyz").json()["bundle"] == before


def test_reload_refuses_a_bundle_the_configured_strategy_does_not_fit(bundles):
    with serve_in_process(bundles["squashed_gaussian"], token=TOKEN, strategy="density") as client:
        r = client.post("/admin/reload", json={"bundle": str(bundles["categorical"])}, headers=AUTH)
        assert r.status_code == 422
        assert "'density' does not fit" in r.json()["detail"]
        assert client.post("/act", json={"observation": OBS}).json()["strategy"] == "density"


@pytest.mark.parametrize(
    ("headers", "status"),
    [
        ({}, 401),
        ({"authorization": "Bearer"}, 401),
        ({"authorization": "Basic dXNlcjpwYXNz"}, 401),
        ({"authorization": "Bearer wrong"}, 403),
        ({"authorization": f"Bearer {TOKEN}x"}, 403),
        ({"authorization": f"Bearer {TOKEN[:-1]}"}, 403),
    ],
)
def test_admin_needs_the_token(admin_client, bundles, headers, status):
    r = admin_client.post("/admin/reload", json={"bundle": str(bundles["other"])}, headers=headers)
    assert r.status_code == status
    if status == 401:
        assert r.headers["www-authenticate"] == "Bearer"
    assert admin_client.get("/info").json()["bundle"] != ""  # unchanged
    assert (
        admin_client.post("/act", json={"observation": OBS}).json()["bundle"]
        == admin_client.get("/readyz").json()["bundle"]
    )


def test_token_is_checked_before_the_body(admin_client):
    r = admin_client.post(
        "/admin/reload", content=b"{bad", headers={"content-type": "application/json"}
    )
    assert r.status_code == 401


def test_admin_routes_are_off_without_a_token(bundles):
    with serve_in_process(bundles["squashed_gaussian"]) as client:
        r = client.post("/admin/reload", json={"bundle": str(bundles["other"])}, headers=AUTH)
        assert r.status_code == 404
        assert "/admin/reload" not in client.get("/openapi.json").json()["paths"]


def _same_manifest_other_weights(src, dst):
    """A copy of ``src`` whose member-3 weights differ (finite, sha256 fixed up) under the very
    manifest of ``src``, its bundle_id included."""
    import hashlib

    from safetensors.torch import load_file, save_file

    shutil.copytree(src, dst)
    name = "policies/member-3.safetensors"
    tensors = load_file(dst / name)
    save_file({k: v + 0.5 for k, v in tensors.items()}, dst / name)
    manifest = json.loads((dst / "manifest.json").read_text())
    manifest["files"][name] = hashlib.sha256((dst / name).read_bytes()).hexdigest()
    (dst / "manifest.json").write_text(json.dumps(manifest))
    return dst


def test_the_served_id_changes_with_the_weights_and_not_with_a_copy(
    admin_client, bundles, tmp_path
):
    before = admin_client.post("/act", json={"observation": OBS}).json()["bundle"]
    copy = shutil.copytree(bundles["squashed_gaussian"], tmp_path / "copy")
    r = admin_client.post("/admin/reload", json={"bundle": str(copy)}, headers=AUTH)
    assert r.status_code == 200 and r.json()["bundle"] == before  # identical files, same id
    changed = _same_manifest_other_weights(bundles["squashed_gaussian"], tmp_path / "changed")
    r = admin_client.post("/admin/reload", json={"bundle": str(changed)}, headers=AUTH)
    assert r.status_code == 200, r.text
    new = r.json()["bundle"]
    assert new != before and new.startswith(f"{before}-")  # the manifest's id + the digest
    assert admin_client.post("/act", json={"observation": OBS}).json()["bundle"] == new
    assert admin_client.get("/info").json()["bundle"] == new
    assert f'seerl_bundle_info{{bundle="{new}"}} 1.0' in admin_client.get("/metrics").text
    page = admin_client.get("/").text
    assert f"<dt>bundle</dt><dd>{new}</dd>" in page and f"<dd>{before}</dd>" not in page
