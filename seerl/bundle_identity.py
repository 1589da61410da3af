"""A bundle's identity: the sha256 digests of its files and the id it is served under.

``seerl.bundle`` re-exports these; ``write_bundle`` ends every ``bundle_id`` with
:func:`content_digest`, and the loader serves a verified bundle as :func:`bundle_identity`.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

__all__ = ["bundle_identity", "content_digest", "sha256_bytes", "sha256_file"]


def content_digest(files: Mapping[str, str], members: Iterable[Mapping[str, Any]]) -> str:
    """12 hex digits over the files' sha256 entries and the selected members' indices.

    ``write_bundle`` ends every ``bundle_id`` with it; the loader recomputes it from the verified
    manifest (:func:`bundle_identity`), so the id a server reports is bound to the bytes it serves.
    """
    content = hashlib.sha256()
    for name, digest in sorted(files.items()):
        content.update(f"{name}:{digest}\n".encode())
    chosen = [m["index"] for m in members if m.get("selected")]
    content.update(json.dumps(chosen).encode())
    return content.hexdigest()[:12]


def bundle_identity(manifest: Mapping[str, Any]) -> str:
    """The id a verified bundle is served under (``/info``, every answer, metrics, the page).

    The manifest's ``bundle_id`` when it already ends with the content digest of the files
    (every bundle ``write_bundle`` wrote), else ``bundle_id`` with the digest appended: a
    bundle whose weights were changed under a copied ``bundle_id`` never shares the original's
    id, and identical files always give the same id. ``manifest`` must be verified
    (:func:`verify_bundle`): the digest trusts its sha256 entries.
    """
    given = str(manifest["bundle_id"])
    digest = content_digest(manifest["files"], manifest["members"])
    return given if given.endswith(f"-{digest}") else f"{given}-{digest}"


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()
