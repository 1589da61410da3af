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

MEMBER = "policies/member-2.safetensors"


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


def _write_manifest(dest: Path, manifest: dict) -> None:
    (dest / "manifest.json").write_text(json.dumps(manifest, indent=2))


def _rehash(dest: Path, name: str, file: Path | None = None) -> None:
    manifest = _manifest(dest)
    manifest["files"][name] = hashlib.sha256((file or dest / name).read_bytes()).hexdigest()
    _write_manifest(dest, manifest)


def truncated(dest: Path, marker: Path) -> None:
    path = dest / MEMBER
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def bit_flipped(dest: Path, marker: Path) -> None:
    path = dest / MEMBER
    data = bytearray(path.read_bytes())
    data[len(data) * 2 // 3] ^= 0x10
    path.write_bytes(bytes(data))


def wrong_version(dest: Path, marker: Path) -> None:
    manifest = _manifest(dest)
    manifest["format_version"] = 99
    _write_manifest(dest, manifest)


def missing_file(dest: Path, marker: Path) -> None:
    (dest / MEMBER).unlink()


def missing_manifest(dest: Path, marker: Path) -> None:
    (dest / "manifest.json").unlink()


def symlink_escape(dest: Path, marker: Path) -> None:
    """The member file is a symlink to an identical copy outside the bundle (sha256 matches)."""
    outside = dest.parent / f"{dest.name}-outside.safetensors"
    shutil.copyfile(dest / MEMBER, outside)
    (dest / MEMBER).unlink()
    (dest / MEMBER).symlink_to(outside)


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
    shutil.copyfile(dest / MEMBER, outside)
    manifest = _manifest(dest)
    manifest["files"][f"policies/../../{outside.name}"] = hashlib.sha256(
        outside.read_bytes()
    ).hexdigest()
    _write_manifest(dest, manifest)


def absolute_path(dest: Path, marker: Path) -> None:
    """The manifest lists an absolute path (a real file there, with the right sha256)."""
    outside = dest.parent / "absolute.safetensors"
    shutil.copyfile(dest / MEMBER, outside)
    manifest = _manifest(dest)
    manifest["files"][str(outside.resolve())] = hashlib.sha256(outside.read_bytes()).hexdigest()
    _write_manifest(dest, manifest)


def pickle_as_weights(dest: Path, marker: Path) -> None:
    """The member's weights file holds a pickle (what torch.save writes), sha256 fixed: a loader
    that falls back to ``torch.load``/``pickle.load`` would run it."""
    (dest / MEMBER).write_bytes(pickle_payload(marker))
    _rehash(dest, MEMBER)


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

    tensors = load_file(dest / MEMBER)
    save_file(
        {k: torch.zeros(*(s + 1 for s in v.shape)) for k, v in tensors.items()}, dest / MEMBER
    )
    _rehash(dest, MEMBER)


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
    "wrong_shapes": (wrong_shapes, "member-2.safetensors"),
}


def make_bad_bundle(good: Path, dest: Path, name: str, marker: Path) -> tuple[Path, str]:
    """A copy of ``good`` at ``dest`` broken as ``name``; returns (path, expected reason)."""
    maker, reason = BAD_BUNDLES[name]
    shutil.copytree(good, dest, symlinks=True)
    maker(dest, marker)
    return dest, reason
