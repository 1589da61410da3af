"""Corrupted and hostile bundles, each with the reason a loader must give for refusing it.

Every maker copies a good bundle to ``dest`` and breaks one thing. Where a file is replaced, the
manifest's sha256 is fixed to match, so the refusal has to come from the check that is meant to
catch it, not from the checksum. The pickle payloads would create ``marker`` when unpickled: a
loader that ever runs ``pickle.load``/``torch.load`` on them leaves the marker behind.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import shutil
from collections.abc import Callable
from pathlib import Path


class Payload:
    """Unpickling this calls ``os.mkdir(marker)``: proof that a loader executed pickled code."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return os.mkdir, (self.marker,)


def pickle_payload(marker: Path) -> bytes:
    return pickle.dumps(Payload(marker))


def _manifest(dest: Path) -> dict:
    return json.loads((dest / "manifest.json").read_text())


def selected_member(dest: Path) -> str:
    """The weights file of the bundle's first selected member (what `seerl serve` loads)."""
    index = next(m["index"] for m in _manifest(dest)["members"] if m.get("selected"))
    return f"policies/member-{index}.safetensors"


def _write_manifest(dest: Path, manifest: dict) -> None:
    (dest / "manifest.json").write_text(json.dumps(manifest, indent=2))


def _rehash(dest: Path, name: str, file: Path | None = None) -> None:
    manifest = _manifest(dest)
    manifest["files"][name] = hashlib.sha256((file or dest / name).read_bytes()).hexdigest()
    _write_manifest(dest, manifest)


def truncated(dest: Path, marker: Path) -> None:
    path = dest / selected_member(dest)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def bit_flipped(dest: Path, marker: Path) -> None:
    path = dest / selected_member(dest)
    data = bytearray(path.read_bytes())
    data[len(data) * 2 // 3] ^= 0x10
    path.write_bytes(bytes(data))


def wrong_version(dest: Path, marker: Path) -> None:
    manifest = _manifest(dest)
    manifest["format_version"] = 99
    _write_manifest(dest, manifest)


def missing_file(dest: Path, marker: Path) -> None:
    (dest / selected_member(dest)).unlink()


def missing_manifest(dest: Path, marker: Path) -> None:
    (dest / "manifest.json").unlink()


def symlink_escape(dest: Path, marker: Path) -> None:
    """The member file is a symlink to an identical copy outside the bundle (sha256 matches)."""
    outside = dest.parent / f"{dest.name}-outside.safetensors"
    member = dest / selected_member(dest)
    shutil.copyfile(member, outside)
    member.unlink()
    member.symlink_to(outside)


def symlinked_directory(dest: Path, marker: Path) -> None:
    """``policies/`` itself is a symlink to a copy outside the bundle."""
    outside = dest.parent / f"{dest.name}-outside-policies"
    shutil.copytree(dest / "policies", outside)
    shutil.rmtree(dest / "policies")
    (dest / "policies").symlink_to(outside, target_is_directory=True)


def symlinked_manifest(dest: Path, marker: Path) -> None:
    """manifest.json is a symlink to a copy outside the bundle."""
    outside = dest.parent / f"{dest.name}-outside-manifest.json"
    shutil.copyfile(dest / "manifest.json", outside)
    (dest / "manifest.json").unlink()
    (dest / "manifest.json").symlink_to(outside)


def path_traversal(dest: Path, marker: Path) -> None:
    """The manifest lists ``../x`` (a real file there, with the right sha256)."""
    outside = dest.parent / "escaped.safetensors"
    shutil.copyfile(dest / selected_member(dest), outside)
    manifest = _manifest(dest)
    manifest["files"][f"policies/../../{outside.name}"] = hashlib.sha256(
        outside.read_bytes()
    ).hexdigest()
    _write_manifest(dest, manifest)


def absolute_path(dest: Path, marker: Path) -> None:
    """The manifest lists an absolute path (a real file there, with the right sha256)."""
    outside = dest.parent / "absolute.safetensors"
    shutil.copyfile(dest / selected_member(dest), outside)
    manifest = _manifest(dest)
    manifest["files"][str(outside.resolve())] = hashlib.sha256(outside.read_bytes()).hexdigest()
    _write_manifest(dest, manifest)


def pickle_as_weights(dest: Path, marker: Path) -> None:
    """The member's weights file holds a pickle (what torch.save writes), sha256 fixed: a loader
    that falls back to ``torch.load``/``pickle.load`` would run it."""
    member = selected_member(dest)
    (dest / member).write_bytes(pickle_payload(marker))
    _rehash(dest, member)


def pickle_listed(dest: Path, marker: Path) -> None:
    """A ``policies/member-2.pt`` pickle added to the bundle and to its manifest."""
    (dest / "policies" / "member-2.pt").write_bytes(pickle_payload(marker))
    _rehash(dest, "policies/member-2.pt")


def pickle_unlisted(dest: Path, marker: Path) -> None:
    """A ``model.pkl`` pickle dropped into the bundle, not in the manifest."""
    (dest / "model.pkl").write_bytes(pickle_payload(marker))


def wrong_shapes(dest: Path, marker: Path) -> None:
    """Valid safetensors of the wrong shapes (sha256 fixed): refused before it can serve."""
    import torch
    from safetensors.torch import load_file, save_file

    member = selected_member(dest)
    tensors = load_file(dest / member)
    save_file(
        {k: torch.zeros(*(s + 1 for s in v.shape)) for k, v in tensors.items()}, dest / member
    )
    _rehash(dest, member)


def _rewrite_member(dest: Path, change) -> None:
    """Replace the member's tensors by ``change(tensors)`` (valid safetensors), sha256 fixed."""
    from safetensors.torch import load_file, save_file

    member = selected_member(dest)
    tensors = load_file(dest / member)
    save_file(change(tensors), dest / member)
    _rehash(dest, member)


def nan_weights(dest: Path, marker: Path) -> None:
    """Every weight of a selected member is NaN: a discrete head would still vote (argmax)."""
    import torch

    _rewrite_member(dest, lambda ts: {k: torch.full_like(v, float("nan")) for k, v in ts.items()})


def inf_weight(dest: Path, marker: Path) -> None:
    """One value of one tensor of a selected member is +Inf."""

    def change(tensors):
        weight = tensors["trunk.0.weight"].clone()
        weight[0, 0] = float("inf")
        return {**tensors, "trunk.0.weight": weight}

    _rewrite_member(dest, change)


def integer_weights(dest: Path, marker: Path) -> None:
    """The right names and shapes, but int64 tensors."""
    import torch

    _rewrite_member(
        dest, lambda ts: {k: torch.ones_like(v, dtype=torch.int64) for k, v in ts.items()}
    )


def huge_header(dest: Path, marker: Path) -> None:
    """The safetensors header length field claims 2^40 bytes (sha256 fixed)."""
    path = dest / selected_member(dest)
    data = path.read_bytes()
    path.write_bytes((1 << 40).to_bytes(8, "little") + data[8:])
    _rehash(dest, selected_member(dest))


def offsets_outside(dest: Path, marker: Path) -> None:
    """A header whose last tensor's data_offsets end past the data (sha256 fixed)."""
    path = dest / selected_member(dest)
    data = path.read_bytes()
    length = int.from_bytes(data[:8], "little")
    header = json.loads(data[8 : 8 + length])
    last = max((k for k in header if k != "__metadata__"), key=lambda k: header[k]["data_offsets"])
    header[last]["data_offsets"][1] += 4096
    raw = json.dumps(header).encode()
    path.write_bytes(len(raw).to_bytes(8, "little") + raw + data[8 + length :])
    _rehash(dest, selected_member(dest))


def deep_manifest(dest: Path, marker: Path) -> None:
    """manifest.json is 200,000 nested arrays (Python's parser would raise RecursionError)."""
    (dest / "manifest.json").write_text("[" * 200_000 + "]" * 200_000)


def deep_selection(dest: Path, marker: Path) -> None:
    """selection.json is 200,000 nested objects (sha256 fixed)."""
    (dest / "selection.json").write_text('{"a":' * 200_000 + "1" + "}" * 200_000)
    _rehash(dest, "selection.json")


def nan_in_manifest(dest: Path, marker: Path) -> None:
    """A member weight of NaN: JSON has no NaN, and a NaN weight would poison weighted votes."""
    manifest = _manifest(dest)
    manifest["members"][2]["weight"] = float("nan")
    (dest / "manifest.json").write_text(json.dumps(manifest))  # allow_nan: writes a bare NaN


def huge_width(dest: Path, marker: Path) -> None:
    """The policy spec's first hidden width is 10^7 (1.4 GB of float32 weights per member, for a
    file of a few kB): refused from the header, never allocated."""
    manifest = _manifest(dest)
    manifest["policy"]["trunk"]["hidden"][0] = 10**7
    _write_manifest(dest, manifest)


def deep_trunk(dest: Path, marker: Path) -> None:
    """A trunk of 100,000 hidden layers."""
    manifest = _manifest(dest)
    manifest["policy"]["trunk"]["hidden"] = [1] * 100_000
    _write_manifest(dest, manifest)


def huge_space(dest: Path, marker: Path) -> None:
    """An observation box of 10^15 elements with one scalar bound (broadcast, it would be 8 PB)."""
    manifest = _manifest(dest)
    manifest["observation_space"] = {
        "type": "box",
        "shape": [100_000, 100_000, 100_000],
        "dtype": "float32",
        "low": "-inf",
        "high": "inf",
    }
    _write_manifest(dest, manifest)


def etc_passwd(dest: Path, marker: Path) -> None:
    """The file list names ``../../../../etc/passwd``, with its real sha256 where it is readable."""
    target = Path("/etc/passwd")
    digest = hashlib.sha256(target.read_bytes()).hexdigest() if target.is_file() else "0" * 64
    manifest = _manifest(dest)
    manifest["files"]["../../../../etc/passwd"] = digest
    _write_manifest(dest, manifest)


# name -> (maker, text the refusal must contain)
BAD_BUNDLES: dict[str, tuple[Callable[[Path, Path], None], str]] = {
    "truncated": (truncated, "sha256 mismatch"),
    "bit_flipped": (bit_flipped, "sha256 mismatch"),
    "wrong_version": (wrong_version, "unknown format_version 99"),
    "missing_file": (missing_file, "listed in the manifest but missing"),
    "missing_manifest": (missing_manifest, "manifest.json: missing"),
    "symlink_escape": (symlink_escape, "symlinks are not allowed"),
    "symlinked_directory": (symlinked_directory, "symlinks are not allowed"),
    "symlinked_manifest": (symlinked_manifest, "symlinks are not allowed"),
    "path_traversal": (path_traversal, "must be relative paths inside the bundle"),
    "absolute_path": (absolute_path, "must be relative paths inside the bundle"),
    "pickle_as_weights": (pickle_as_weights, "not a safetensors file"),
    "pickle_listed": (pickle_listed, "only safetensors and JSON"),
    "pickle_unlisted": (pickle_unlisted, "not listed in the manifest"),
    "wrong_shapes": (wrong_shapes, "member-2.safetensors: tensor"),
    "nan_weights": (nan_weights, "NaN and 0 Inf of"),
    "inf_weight": (inf_weight, "'trunk.0.weight' is not finite (0 NaN and 1 Inf"),
    "integer_weights": (integer_weights, "weights are floating point"),
    "huge_header": (huge_header, "its header claims 1099511627776 bytes"),
    "offsets_outside": (offsets_outside, "do not lie in the"),
    "deep_manifest": (deep_manifest, "manifest.json: nested deeper than 64 levels"),
    "deep_selection": (deep_selection, "selection.json: nested deeper than 64 levels"),
    "nan_in_manifest": (nan_in_manifest, "NaN is not a JSON number"),
    "huge_width": (huge_width, "the policy spec needs 360,000,098 parameters"),
    "deep_trunk": (deep_trunk, "at most 64"),
    "huge_space": (huge_space, "a box space of 1000000000000000 elements"),
    "etc_passwd": (etc_passwd, "must be relative paths inside the bundle"),
}


def make_bad_bundle(good: Path, dest: Path, name: str, marker: Path) -> tuple[Path, str]:
    """A copy of ``good`` at ``dest`` broken as ``name``; returns (path, expected reason)."""
    maker, reason = BAD_BUNDLES[name]
    shutil.copytree(good, dest, symlinks=True)
    maker(dest, marker)
    return dest, reason
