"""Bundle round trip and refusal of anything that does not verify (docs/bundle-format.md)."""

import json
import os
import shutil

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from seerl.bundle import (
    BundleError,
    content_digest,
    load_bundle,
    read_manifest,
    sha256_file,
    verify_bundle,
)
from seerl.bundle_write import write_bundle
from seerl.embedded import embedded_bundles
from seerl.policies import MemberPolicy, PolicySpec, build_member
from seerl.spaces import BoxSpace, DiscreteSpace, space_to_json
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
    assert manifest["format_version"] == 2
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


# --- format 2: members with their own algorithm and policy; format 1 still loads ---------------

MIX_OBS = BoxSpace((4,), "float32", np.full(4, -np.inf), np.full(4, np.inf))
MIX_ACTIONS = DiscreteSpace(2)
MIX_SPECS = {
    "a2c": {"trunk": {"hidden": [8, 8], "activation": "tanh"}, "head": {"type": "categorical"}},
    "acer": {"trunk": {"hidden": [8, 8], "activation": "relu"}, "head": {"type": "categorical"}},
    "dqn": {"trunk": {"hidden": [8], "activation": "relu"}, "head": {"type": "qvalues"}},
}


def make_mixed_bundle(out, algos=("a2c", "acer", "a2c", "dqn"), normalized=(0, 2, 3)):
    tensors, records = {}, []
    for k, algo in enumerate(algos):
        torch.manual_seed(k)
        policy = MemberPolicy(PolicySpec.from_json(MIX_SPECS[algo]), MIX_OBS, MIX_ACTIONS)
        tensors[k] = {n: t.clone() for n, t in policy.state_dict().items()}
        records.append(
            {"index": k, "cycle": k + 1, "step": 100 * (k + 1), "weight": 0.25, "selected": True,
             "algorithm": algo, "policy": MIX_SPECS[algo]}
        )  # fmt: skip
    manifest = {
        "env": {"id": "CartPole-v1", "kwargs": {}, "wrappers": []},
        "observation_space": space_to_json(MIX_OBS),
        "action_space": space_to_json(MIX_ACTIONS),
        "algorithm": {"name": "mixed", "algos": "a2c:2,acer:1,dqn:1"},
        "policy": None,
        "members": records,
        "default_strategy": "majority_vote",
    }
    norm = {k: (torch.full((4,), 0.5 * k), torch.full((4,), 1.0 + k)) for k in normalized}
    return write_bundle(out, manifest, tensors, normalization=norm or None)


def test_format_2_members_carry_their_own_algorithm_and_policy(tmp_path):
    path = make_mixed_bundle(tmp_path / "b")
    manifest = json.loads((path / "manifest.json").read_text())
    assert manifest["format_version"] == 2 and manifest["policy"] is None
    assert [m.get("normalized", True) for m in manifest["members"]] == [True, False, True, True]
    bundle = load_bundle(path)
    assert bundle.algorithms == ["a2c", "acer", "a2c", "dqn"]
    assert [s.head for s in bundle.specs] == [
        "categorical",
        "categorical",
        "categorical",
        "qvalues",
    ]
    with pytest.raises(BundleError, match="different policy specs"):
        bundle.spec  # noqa: B018
    ensemble = bundle.ensemble()
    assert ensemble.group_members == ((0, 2), (1,), (3,))
    obs = torch.randn(6, 4) * 2
    out = ensemble(obs)
    for k, (spec, weights) in enumerate(
        zip(bundle.specs, bundle.read_member_weights(), strict=True)
    ):
        x = obs  # member 1 was trained without normalisation: raw observations
        if k != 1:  # VecNormalize with member k's statistics (mean 0.5 k, var 1 + k)
            x = ((obs - 0.5 * k) / torch.sqrt(torch.tensor(1.0 + k + 1e-8))).clamp(-10, 10)
        ref = build_member(spec, MIX_OBS, MIX_ACTIONS, weights)(x)
        torch.testing.assert_close(out.logits[k], ref.logits)
        assert torch.equal(out.action[k], ref.action)
    # A subset of one architecture has one spec again.
    assert load_bundle(path, members=[2, 0]).spec.activation == "tanh"


def test_format_2_refuses_members_it_cannot_read(tmp_path):
    path = make_mixed_bundle(tmp_path / "b", normalized=())
    manifest = json.loads((path / "manifest.json").read_text())
    del manifest["members"][1]["policy"]  # and no top-level spec to fall back on
    (path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(BundleError, match="member 1: no policy spec"):
        load_bundle(path)
    manifest["members"][1]["policy"] = MIX_SPECS["acer"]
    manifest["members"][2]["algorithm"] = 7
    (path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(BundleError, match="member 2: 'algorithm' must be a string"):
        load_bundle(path)
    manifest["members"][2]["algorithm"] = "a2c"
    manifest["format_version"] = 3
    (path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(
        BundleError, match="unknown format_version 3; this SEERL reads versions 1, 2"
    ):
        load_bundle(path)
    with pytest.raises(BundleError, match="members \\[1\\] have no policy spec"):
        write_bundle(
            tmp_path / "c",
            {**manifest, "members": [{**manifest["members"][1], "policy": None}]},
            {
                1: load_bundle(
                    make_mixed_bundle(tmp_path / "d"), members=[1]
                ).read_member_weights()[0]
            },
        )
    assert not (tmp_path / "c").exists()


def test_format_1_bundles_load_unchanged(tmp_path):
    # a format 1 manifest as the exporter wrote it before members carried their own fields
    for case in ("categorical", "squashed_gaussian"):
        path = make_bundle(tmp_path / f"v1-{case}", case)
        manifest = json.loads((path / "manifest.json").read_text())
        manifest["format_version"] = 1
        for member in manifest["members"]:
            member.pop("algorithm", None)
            member.pop("policy", None)
        (path / "manifest.json").write_text(json.dumps(manifest))
        bundle = load_bundle(path)
        assert bundle.algorithms == [manifest["algorithm"]["name"]] * len(bundle.members)
        assert len(bundle.ensemble().group_members) == 1
        assert bundle.spec == PolicySpec.from_json(bundle.manifest["policy"])
    # Format 1 has no per-member fields: a stray one is not read.
    path = make_bundle(tmp_path / "b", "categorical")
    manifest = json.loads((path / "manifest.json").read_text())
    manifest["format_version"] = 1
    manifest["members"][2]["policy"] = {"head": {"type": "gaussian"}}
    manifest["members"][2]["algorithm"] = "other"
    (path / "manifest.json").write_text(json.dumps(manifest))
    bundle = load_bundle(path)
    assert {s.head for s in bundle.specs} == {"categorical"}
    assert bundle.algorithms == ["test"] * len(bundle.members)


def _tensor_bytes(root: object) -> int:
    """Bytes of the distinct tensor storages reachable from ``root`` (not through types,
    modules or functions, which would reach the whole interpreter)."""
    import gc
    import types

    seen_objects, seen_storages, total = set(), set(), 0
    stack = [root]
    while stack:
        obj = stack.pop()
        if id(obj) in seen_objects or isinstance(
            obj, (type, types.ModuleType, types.FunctionType, types.BuiltinFunctionType)
        ):
            continue
        seen_objects.add(id(obj))
        if isinstance(obj, torch.Tensor):
            storage = obj.untyped_storage()
            if storage.data_ptr() not in seen_storages:
                seen_storages.add(storage.data_ptr())
                total += storage.nbytes()
            continue
        stack.extend(gc.get_referents(obj))
    return total


def test_a_loaded_bundle_holds_one_copy_of_the_weights(tmp_path):
    """The stacked ensemble is the only copy of the members' weights a loaded bundle keeps."""
    path = make_bundle(tmp_path / "b", "squashed_gaussian", m_total=5, selected=(0, 1, 2, 3, 4))
    bundle = load_bundle(path)
    weights = bundle.read_member_weights()
    file_bytes = sum(t.numel() * t.element_size() for w in weights for t in w.values())
    held = _tensor_bytes(bundle)
    assert file_bytes <= held <= 1.1 * file_bytes
    bundle.kept = weights  # the counter sees a second copy when there is one
    assert _tensor_bytes(bundle) >= 1.9 * file_bytes


# --- the served id is bound to the verified files ----------------------------------------------


def _rehash(path, name: str) -> dict:
    manifest = json.loads((path / "manifest.json").read_text())
    manifest["files"][name] = sha256_file(path / name)
    (path / "manifest.json").write_text(json.dumps(manifest))
    return manifest


def test_the_served_id_is_bound_to_the_verified_files(tmp_path):
    original = make_bundle(tmp_path / "a", "categorical")
    manifest = json.loads((original / "manifest.json").read_text())
    served = load_bundle(original).id
    assert served == manifest["bundle_id"]  # write_bundle's id already ends with the digest
    assert load_bundle(shutil.copytree(original, tmp_path / "same")).id == served
    # Other weights under the copied manifest, its bundle_id included (sha256 fixed up).
    changed = shutil.copytree(original, tmp_path / "changed")
    name = "policies/member-3.safetensors"
    tensors = load_file(changed / name)
    save_file({**tensors, "head.logits.bias": tensors["head.logits.bias"] + 1.0}, changed / name)
    edited = _rehash(changed, name)
    assert edited["bundle_id"] == manifest["bundle_id"]
    other = load_bundle(changed).id
    digest = content_digest(edited["files"], edited["members"])
    assert other == f"{manifest['bundle_id']}-{digest}" and other != served
    # Identical files keep an id, whatever the directory.
    assert load_bundle(shutil.copytree(changed, tmp_path / "changed-copy")).id == other
    # Another selection of the same files is another ensemble: another id.
    edited["members"][0]["selected"] = True
    (changed / "manifest.json").write_text(json.dumps(edited))
    assert load_bundle(changed).id not in (served, other)


def test_the_shipped_bundles_keep_their_ids():
    bundles = embedded_bundles()
    assert len(bundles) >= 3
    for path in bundles.values():
        assert load_bundle(path).id == read_manifest(path)["bundle_id"]


@pytest.mark.parametrize("bundle_id", ["", "a\nforged log line", "x" * 201, 7, None])
def test_a_bundle_id_that_cannot_be_printed_is_refused(tmp_path, bundle_id):
    path = make_bundle(tmp_path / "b")
    manifest = json.loads((path / "manifest.json").read_text())
    manifest["bundle_id"] = bundle_id
    (path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(BundleError, match="'bundle_id' must be a string of 1 to 200 printable"):
        load_bundle(path)


def test_a_written_bundle_is_readable_by_other_users(tmp_path):
    """write_bundle's temporary directory (0700 from mkdtemp) is opened up before the rename,
    so a server running as another user (the Docker image's) can read a mounted bundle."""
    import stat

    path = make_bundle(tmp_path / "b", "categorical")
    mode = stat.S_IMODE(path.stat().st_mode)
    assert mode & 0o055 == 0o055, oct(mode)
