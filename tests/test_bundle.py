"""Bundle round trip and refusal of anything that does not verify (DESIGN §6)."""

import json
import os

import pytest
import torch

from seerl.bundle import BundleError, load_bundle, verify_bundle
from tests.factories import make_bundle, random_observations


def test_round_trip_selected_and_all(tmp_path):
    path = make_bundle(
        tmp_path / "b", "squashed_gaussian", m_total=5, selected=(1, 3, 4), normalize=True
    )
    bundle = load_bundle(path)
    assert bundle.member_indices == [1, 3, 4]
    assert bundle.weights == pytest.approx([1 / 3] * 3)
    assert bundle.selection["chosen"] == [1, 3, 4]
    everyone = load_bundle(path, members="all")
    assert everyone.member_indices == [0, 1, 2, 3, 4]
    obs = random_observations("squashed_gaussian", 5)
    a = bundle.ensemble()(obs).action
    b = everyone.ensemble()(obs).action
    torch.testing.assert_close(a, b[[1, 3, 4]])
    assert load_bundle(path, members=[4, 0]).member_indices == [4, 0]
    manifest = json.loads((path / "manifest.json").read_text())
    assert manifest["format_version"] == 1
    assert set(manifest["files"]) == {
        *(f"policies/member-{k}.safetensors" for k in range(5)),
        "normalization.safetensors",
        "selection.json",
    }
    assert manifest["bundle_id"] == bundle.id


def test_rewriting_replaces_atomically(tmp_path):
    path = make_bundle(tmp_path / "b", seed=0)
    first = load_bundle(path).id
    make_bundle(tmp_path / "b", seed=1)
    assert load_bundle(path).id != first
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b"]  # no temp or backup left


def test_flipped_byte_is_refused_naming_the_file(tmp_path):
    path = make_bundle(tmp_path / "b")
    f = path / "policies" / "member-3.safetensors"
    data = bytearray(f.read_bytes())
    data[-3] ^= 0xFF
    f.write_bytes(bytes(data))
    with pytest.raises(BundleError, match=r"member-3\.safetensors: sha256 mismatch"):
        load_bundle(path)


def test_wrong_format_version_is_refused(tmp_path):
    path = make_bundle(tmp_path / "b")
    m = json.loads((path / "manifest.json").read_text())
    m["format_version"] = 99
    (path / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(BundleError, match="unknown format_version 99"):
        load_bundle(path)


def test_missing_file_and_traversal_are_refused(tmp_path):
    path = make_bundle(tmp_path / "b")
    (path / "policies" / "member-2.safetensors").unlink()
    with pytest.raises(
        BundleError, match=r"member-2\.safetensors: listed in the manifest but missing"
    ):
        verify_bundle(path)
    path = make_bundle(tmp_path / "c")
    m = json.loads((path / "manifest.json").read_text())
    m["files"]["../outside"] = "0" * 64
    (path / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(BundleError, match="relative paths inside the bundle"):
        verify_bundle(path)


def test_symlink_is_refused(tmp_path):
    path = make_bundle(tmp_path / "b")
    target = path / "policies" / "member-0.safetensors"
    outside = tmp_path / "elsewhere.safetensors"
    os.replace(target, outside)
    target.symlink_to(outside)
    with pytest.raises(BundleError, match="symlinks are not allowed"):
        verify_bundle(path)


def test_not_json_and_not_a_dir(tmp_path):
    path = make_bundle(tmp_path / "b")
    (path / "manifest.json").write_text("{not json")
    with pytest.raises(BundleError, match="not valid JSON"):
        load_bundle(path)
    with pytest.raises(BundleError, match="not a bundle directory"):
        load_bundle(tmp_path / "nope")


def test_unknown_member_subset(tmp_path):
    path = make_bundle(tmp_path / "b")
    with pytest.raises(BundleError, match=r"unknown members \[9\]"):
        load_bundle(path, members=[9])
