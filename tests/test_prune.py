"""``seerl prune``: a bundle holding only the members it serves answers as the full one did."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from seerl.bundle import BundleError, verify_bundle
from seerl.cli import main
from seerl.embedded import embedded_bundle
from seerl.prune import members_to_keep, prune_bundle
from seerl.served import ServedEnsemble
from seerl.spaces import space_from_json
from tests.factories import make_mixed_bundle

HOPPER = embedded_bundle("hopper-sac")  # selected [1, 2, 4], default answer [4], 6 members


def _observations(served: ServedEnsemble, n: int) -> np.ndarray:
    space = space_from_json(served.bundle.manifest["observation_space"])
    rng = np.random.default_rng(0)
    return rng.normal(size=(n, *space.shape)).astype(np.float32)


@pytest.mark.parametrize(("keep", "kept"), [("served", [1, 2, 4]), ("default", [4])])
def test_a_pruned_bundle_answers_as_the_full_one(tmp_path, keep, kept):
    out = prune_bundle(HOPPER, tmp_path / "pruned", keep)
    manifest = verify_bundle(out)
    assert [r["index"] for r in manifest["members"]] == kept
    assert manifest["pruned"] == {
        "from": json.loads((HOPPER / "manifest.json").read_text())["bundle_id"],
        "dropped": sorted({0, 1, 2, 3, 4, 5} - set(kept)),
    }
    assert sorted(p.name for p in (out / "policies").iterdir()) == [
        f"member-{i}.safetensors" for i in kept
    ]
    full, pruned = ServedEnsemble.load(HOPPER), ServedEnsemble.load(out)
    assert pruned.id != full.id
    obs = _observations(full, 32)
    requests = [{}] + ([{"strategy": "average"}] if keep == "served" else [])
    for request in requests:
        a, b = full.act_batch(obs, **request), pruned.act_batch(obs, **request)
        assert a.members == b.members and a.strategy == b.strategy
        np.testing.assert_array_equal(a.actions, b.actions)
    assert pruned.bundle.manifest["decision"] == full.bundle.manifest["decision"]


def test_a_pruned_bundle_is_smaller_and_the_command_says_by_how_much(tmp_path, capsys):
    assert main(["prune", "hopper-sac", "--out", str(tmp_path / "p"), "--keep", "default"]) == 0
    said = capsys.readouterr().out
    assert "members [4]" in said and "dropped [0, 1, 2, 3, 5]" in said
    size = sum(f.stat().st_size for f in (tmp_path / "p").rglob("*") if f.is_file())
    full = sum(f.stat().st_size for f in HOPPER.rglob("*") if f.is_file())
    assert size < full / 3


def test_pruning_twice_remembers_the_first_bundle(tmp_path):
    once = prune_bundle(HOPPER, tmp_path / "once", "served")
    twice = prune_bundle(once, tmp_path / "twice", "default")
    assert verify_bundle(twice)["pruned"]["from"] == verify_bundle(once)["pruned"]["from"]
    assert verify_bundle(twice)["pruned"]["dropped"] == [0, 1, 2, 3, 5]


@pytest.mark.parametrize(
    ("keep", "words"),
    [
        ([0, 1], "members [4] play the bundle's default answer"),
        ([4, 9], "unknown members [9]"),
        ("everything", "keep must be one of"),
    ],
)
def test_what_cannot_be_kept_is_refused(keep, words):
    manifest = verify_bundle(HOPPER)
    with pytest.raises(BundleError, match=words.replace("[", r"\[").replace("]", r"\]")):
        members_to_keep(manifest, keep)


def test_a_bundle_without_a_decision_has_no_default_to_keep():
    manifest = dict(verify_bundle(HOPPER), default_members=None)
    with pytest.raises(BundleError, match="no decision"):
        members_to_keep(manifest, "default")
    assert members_to_keep(manifest, "served") == [1, 2, 4]


def test_a_tampered_bundle_is_refused_and_nothing_is_written(tmp_path, capsys):
    copy = tmp_path / "copy"
    shutil.copytree(HOPPER, copy)
    weights = copy / "policies" / "member-4.safetensors"
    data = bytearray(weights.read_bytes())
    data[-1] ^= 0xFF
    weights.write_bytes(bytes(data))
    assert main(["prune", str(copy), "--out", str(tmp_path / "out")]) == 2
    assert "sha256 mismatch" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    assert main(["prune", str(copy), "--out", str(copy)]) == 2
    assert "is the bundle itself" in capsys.readouterr().err
    assert main(["prune", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    assert "does not exist" in capsys.readouterr().err


@pytest.mark.parametrize("kept", [[1, 2], [1, 3], [0, 2]])
def test_each_kept_member_keeps_its_own_normalisation(tmp_path, kept):
    """Members 0 and 2 normalise observations, 1 and 3 do not."""
    full = make_mixed_bundle(tmp_path / "full", "continuous", normalized=(0, 2))
    out = prune_bundle(full, tmp_path / "pruned", kept)
    manifest = verify_bundle(out)
    assert (manifest["normalization"] is None) == (not {0, 2} & set(kept))
    a = ServedEnsemble.load(full, members=kept)
    b = ServedEnsemble.load(out, members="all")
    obs = _observations(a, 16)
    for strategy in ("average", "density"):
        np.testing.assert_array_equal(
            a.act_batch(obs, strategy=strategy).actions, b.act_batch(obs, strategy=strategy).actions
        )
