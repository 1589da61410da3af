"""``seerl prune``: a bundle holding only the members it serves.

A run's bundle carries every snapshot (M of them, plus the weight average), so that the decision
and the paper's selection can be replayed and any member named in a request. A deployment that
serves the default answer and the selection's ensemble needs fewer: for an Atari bundle of DER's
network each member is 2.4 MB. Pruning keeps the listed members' weights and statistics and
writes a new bundle (its own ``bundle_id`` and sha256 list, written atomically); the manifest's
``pruned`` records what it came from and what was left out. The decision table and selection
stay as measured: a candidate whose members are gone is not served (``auto`` leaves it out, a
request naming its members gets a 422 that lists the bundle's members).
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from seerl.bundle import (
    MANIFEST,
    NORMALIZATION,
    SELECTION,
    BundleError,
    default_member_set,
    member_file,
    verify_bundle,
)
from seerl.bundle_read import load_tensors, read_json
from seerl.bundle_write import write_bundle
from seerl.cli import HelpFormatter

KEEP_RULES = ("served", "default")


def members_to_keep(manifest: dict[str, Any], keep: str | Iterable[int]) -> list[int]:
    """The member indices ``keep`` names, in the manifest's order.

    ``served``: what ``seerl serve`` loads by default, the selection's members and the default
    answer's; ``default``: the default answer's alone; else the indices themselves, which must
    include the default answer's members.
    """
    indices = [int(r["index"]) for r in manifest["members"]]
    default = default_member_set(manifest)
    if keep == "served":
        wanted = {int(r["index"]) for r in manifest["members"] if r.get("selected")} | default
    elif keep == "default":
        if not default:
            raise BundleError(
                "this bundle has no decision (no default_members): keep 'served' or name the "
                f"members to keep, of {indices}"
            )
        wanted = set(default)
    elif isinstance(keep, str):
        raise BundleError(f"keep must be one of {KEEP_RULES} or member indices, got {keep!r}")
    else:
        wanted = {int(i) for i in keep}
        unknown = sorted(wanted - set(indices))
        if unknown:
            raise BundleError(f"unknown members {unknown}; the bundle has {indices}")
        lost = sorted(default - wanted)
        if lost:
            raise BundleError(
                f"members {lost} play the bundle's default answer; a pruned bundle must keep them"
            )
    if not wanted:
        raise BundleError(f"nothing to keep: no member is selected; name them, of {indices}")
    return [i for i in indices if i in wanted]


def prune_bundle(
    source: str | os.PathLike, out: str | os.PathLike, keep: str | Iterable[int] = "served"
) -> Path:
    """Write the bundle at ``source`` with only the members ``keep`` names
    (:func:`members_to_keep`) to ``out``; every file of ``source`` is checked first."""
    root = Path(source)
    manifest = verify_bundle(root)
    kept = members_to_keep(manifest, keep)
    tensors = {i: load_tensors(root / member_file(i), member_file(i)) for i in kept}
    normalization = None
    if manifest.get("normalization"):
        stats = load_tensors(root / NORMALIZATION, NORMALIZATION)
        normalization = {
            i: (stats[f"member-{i}.mean"], stats[f"member-{i}.var"])
            for i in kept
            if f"member-{i}.mean" in stats
        }
    selection = read_json(root / SELECTION, SELECTION) if SELECTION in manifest["files"] else None
    records = [r for r in manifest["members"] if int(r["index"]) in kept]
    records = [{k: v for k, v in r.items() if k != "normalized"} for r in records]
    dropped = [int(r["index"]) for r in manifest["members"] if int(r["index"]) not in kept]
    previous = manifest.get("pruned") or {}
    new = {
        k: v
        for k, v in manifest.items()
        if k not in ("format_version", "bundle_id", "files", "normalization")
    }
    new.update(
        members=records,
        pruned={
            "from": previous.get("from", manifest["bundle_id"]),
            "dropped": sorted(set(dropped) | set(previous.get("dropped", []))),
        },
    )
    return write_bundle(
        out,
        new,
        tensors,
        normalization=normalization or None,
        normalization_params=manifest.get("normalization") or None,
        selection=selection,
    )


def bundle_bytes(root: Path) -> int:
    """The bytes of a bundle: its manifest and every file it lists."""
    files = verify_bundle(root)["files"]
    return (root / MANIFEST).stat().st_size + sum((root / n).stat().st_size for n in files)


def build_parser(command: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=f"seerl {command}",
        description="Write a bundle that holds only the members it serves: the selection's "
        "members and the default answer's (served), the default answer's alone (default), or "
        "the members named. Every file is checked against the manifest first; the new bundle "
        "has its own id and records what it was pruned from.",
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "bundle",
        metavar="BUNDLE",
        help="bundle directory (or a run directory holding one, or the name of an embedded bundle)",
    )
    p.add_argument("--out", metavar="OUT_DIR", type=Path, required=True, help="the new bundle")
    p.add_argument(
        "--keep",
        default="served",
        metavar="served|default|K,K,...",
        help="the members to keep: served (what seerl serve loads by default), default (the "
        "default answer's members alone) or member indices",
    )
    return p


def _keep_argument(text: str) -> str | list[int]:
    if text in KEEP_RULES:
        return text
    try:
        return [int(k) for k in text.split(",")]
    except ValueError:
        raise BundleError(
            f"--keep must be served, default or member indices like 1,4; got {text!r}"
        ) from None


def run(command: str, args: argparse.Namespace) -> int:
    from seerl.embedded import bundle_argument

    source = bundle_argument(args.bundle, command)
    if args.out.resolve() == source.resolve():
        raise BundleError(f"--out {args.out} is the bundle itself; write the pruned one elsewhere")
    out = prune_bundle(source, args.out, _keep_argument(args.keep))
    before, manifest = bundle_bytes(source), verify_bundle(out)
    after = bundle_bytes(out)
    kept = [int(r["index"]) for r in manifest["members"]]
    print(
        f"wrote {out}: members {kept} of {source} (dropped {manifest['pruned']['dropped']}), "
        f"{after / 1e6:.1f} MB (was {before / 1e6:.1f} MB)"
    )
    return 0
