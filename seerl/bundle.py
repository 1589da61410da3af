"""The bundle: the trainer ⇄ server contract (docs/bundle-format.md).

A directory::

    manifest.json                     format version, env, spaces, algorithm, policy spec,
                                      members, selection summary, default strategy, sha256 of files;
                                      optionally the run's LR schedule (seerl.lr_schedule)
    policies/member-K.safetensors     exported policy weights of snapshot K
    normalization.safetensors         per-member observation statistics (when training used them)
    selection.json                    the full selection result

Format 2 (written now) lets each member carry its own ``algorithm`` and ``policy`` spec, so one
bundle can hold members of several learners (baseline B2); format 1 bundles still load, every
member under the top-level spec. ``docs/bundle-format.md`` documents every field.

No pickle anywhere: weights in safetensors, structure in JSON. :func:`seerl.bundle_write.write_bundle`
builds the bundle in a temporary sibling directory and renames it into place, so a crash never leaves half a
bundle; :func:`load_bundle` verifies the format version and every file's sha256 before it trusts
anything, and refuses paths that leave the bundle (``..``, absolute paths, symlinks).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from dataclasses import InitVar, dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

import torch
from torch import Tensor

from seerl.bundle_identity import bundle_identity, sha256_file
from seerl.bundle_identity import content_digest as content_digest  # re-exported
from seerl.bundle_identity import sha256_bytes as sha256_bytes  # re-exported
from seerl.bundle_read import (
    FLOAT_DTYPES,
    BundleError,
    check_fits,
    load_tensors,
    read_json,
    read_safetensors_header,
)
from seerl.ensemble import ObsNormalization, StackedEnsemble
from seerl.policies import PolicySpec, expected_shapes, obs_dim
from seerl.spaces import Space, space_from_json

FORMAT_VERSION = 2  # what write_bundle writes
SUPPORTED_VERSIONS = (1, 2)  # what load_bundle reads
MANIFEST = "manifest.json"
SELECTION = "selection.json"
NORMALIZATION = "normalization.safetensors"
ALLOWED_SUFFIXES = (".safetensors", ".json")  # the only kinds of file a bundle holds
MAX_ID_CHARS = 200  # a bundle_id goes into every answer, the metrics and the logs
RUN_BUNDLE = "bundle"  # where `seerl train` writes a run's bundle: RUN_DIR/bundle


def member_file(index: int) -> str:
    return f"policies/member-{index}.safetensors"


def member_policy_json(manifest: Mapping[str, Any], record: Mapping[str, Any]) -> Any:
    """The policy spec (JSON) of one member: its own in format 2 when it has one, else the
    top-level ``policy`` (format 1 has only that one)."""
    own = record.get("policy") if manifest.get("format_version", 1) >= 2 else None
    return own if own is not None else manifest.get("policy")


def member_algorithm(manifest: Mapping[str, Any], record: Mapping[str, Any]) -> str | None:
    """The learner of one member: its own ``algorithm`` in format 2, else the bundle's."""
    own = record.get("algorithm") if manifest.get("format_version", 1) >= 2 else None
    if own is not None:
        return str(own)
    algorithm = manifest.get("algorithm")
    name = algorithm.get("name") if isinstance(algorithm, Mapping) else algorithm
    return None if name is None else str(name)


@dataclass
class Bundle:
    """A verified bundle in memory: the manifest and the weights of the members asked for."""

    path: Path
    manifest: dict
    members: list[dict]  # manifest member records of the loaded members, in load order
    # their weights, same order: stacked into the ensemble at construction and not kept (the
    # stack is the one copy in memory; ``read_member_weights`` reads them again)
    tensors: InitVar[list[dict[str, Tensor]]]
    normalization: ObsNormalization | None
    selection: dict | None = None
    observation_space: Space = field(init=False)
    action_space: Space = field(init=False)
    specs: list[PolicySpec] = field(init=False)  # policy spec of each loaded member
    algorithms: list[str | None] = field(init=False)  # learner of each loaded member
    _ensemble: StackedEnsemble = field(init=False, repr=False)
    _id: str = field(init=False, repr=False)  # bundle_identity, computed once

    def __post_init__(self, tensors: list[dict[str, Tensor]]) -> None:
        self._id = bundle_identity(self.manifest)
        self.observation_space = space_from_json(self.manifest["observation_space"])
        self.action_space = space_from_json(self.manifest["action_space"])
        self.specs = [
            PolicySpec.from_json(member_policy_json(self.manifest, r)) for r in self.members
        ]
        self.algorithms = [member_algorithm(self.manifest, r) for r in self.members]
        # ValueError when names or shapes do not fit a member's spec (load_bundle names it)
        self._ensemble = StackedEnsemble(
            self.specs, self.observation_space, self.action_space, tensors, self.normalization
        )

    @property
    def spec(self) -> PolicySpec:
        """The policy spec the loaded members share; a mixed selection has none (see ``specs``)."""
        if any(s != self.specs[0] for s in self.specs[1:]):
            raise BundleError(
                "the loaded members have different policy specs (a mixed bundle); use "
                "Bundle.specs or the ensemble's per-member heads"
            )
        return self.specs[0]

    @property
    def id(self) -> str:
        """The served id: the manifest's ``bundle_id`` bound to the content (:func:`bundle_identity`)."""
        return self._id

    @property
    def member_indices(self) -> list[int]:
        return [int(m["index"]) for m in self.members]

    @property
    def weights(self) -> list[float]:
        return [float(m.get("weight", 0.0)) for m in self.members]

    def ensemble(self) -> StackedEnsemble:
        """The loaded members stacked into one fused forward."""
        return self._ensemble

    def read_member_weights(self) -> list[dict[str, Tensor]]:
        """The loaded members' weights read again from their files (checked at load), in load
        order: for comparing against single-member networks; serving needs only the stack."""
        return [_load_safetensors(self.path, member_file(int(r["index"]))) for r in self.members]


def _safe_member_path(root: Path, name: str) -> Path:
    """Resolve a manifest file name inside ``root``, refusing anything that could leave it."""
    pure = PurePosixPath(name)
    if pure.is_absolute() or ".." in pure.parts or "\\" in name or not name or name.startswith("~"):
        raise BundleError(
            f"{name!r}: file names in a manifest must be relative paths inside the bundle"
        )
    path = root.joinpath(*pure.parts)
    cur = root
    for part in pure.parts:
        cur = cur / part
        if cur.is_symlink():
            raise BundleError(f"{name!r}: symlinks are not allowed inside a bundle")
    if root.resolve() not in path.resolve().parents:
        raise BundleError(f"{name!r}: resolves outside the bundle directory")
    return path


def read_manifest(path: str | os.PathLike) -> dict:
    """Read and check the manifest (version, required keys); does not hash the files."""
    root = Path(path)
    if not root.exists():
        raise BundleError(f"{root} does not exist: not a bundle directory")
    if not root.is_dir():
        raise BundleError(f"{root}: not a bundle directory")
    if (root / MANIFEST).is_symlink():  # like every file of a bundle, it must live inside it
        raise BundleError(f"{MANIFEST}: symlinks are not allowed inside a bundle")
    manifest = read_json(root / MANIFEST, MANIFEST)
    if not isinstance(manifest, dict):
        raise BundleError(f"{MANIFEST}: expected a JSON object")
    version = manifest.get("format_version")
    if isinstance(version, bool) or version not in SUPPORTED_VERSIONS:
        raise BundleError(
            f"{MANIFEST}: unknown format_version {version!r}; this SEERL reads versions "
            f"{', '.join(map(str, SUPPORTED_VERSIONS))}"
        )
    required = (
        "bundle_id",
        "env",
        "observation_space",
        "action_space",
        "algorithm",
        "policy",
        "members",
        "files",
    )
    absent = [k for k in required if k not in manifest]
    if absent:
        raise BundleError(f"{MANIFEST}: missing keys {absent}")
    if not isinstance(manifest["files"], dict) or not isinstance(manifest["members"], list):
        raise BundleError(f"{MANIFEST}: 'files' must be an object and 'members' a list")
    bundle_id = manifest["bundle_id"]
    if not (
        isinstance(bundle_id, str)
        and 0 < len(bundle_id) <= MAX_ID_CHARS
        and bundle_id.isprintable()
    ):
        raise BundleError(
            f"{MANIFEST}: 'bundle_id' must be a string of 1 to {MAX_ID_CHARS} printable "
            f"characters (no newlines or control characters), got {str(bundle_id)[:80]!r}"
        )
    try:
        space_from_json(manifest["observation_space"])
        space_from_json(manifest["action_space"])
        if version == 1 or manifest["policy"] is not None:
            PolicySpec.from_json(manifest["policy"])
    except (ValueError, KeyError, TypeError) as exc:
        raise BundleError(f"{MANIFEST}: {exc}") from exc
    for record in manifest["members"]:
        _check_member_record(manifest, record)
    return manifest


def _check_member_record(manifest: dict, record: Any) -> None:
    """A member record: an object with an integer index; in format 2 its own ``algorithm``
    (a string), ``policy`` (a spec) and ``source`` (an object), where present, must be valid."""
    if not isinstance(record, dict) or isinstance(record.get("index"), bool):
        raise BundleError(f"{MANIFEST}: every member must be an object with an integer 'index'")
    try:
        index = int(record["index"])
    except (KeyError, TypeError, ValueError):
        raise BundleError(f"{MANIFEST}: member {record!r} needs an integer 'index'") from None
    label = f"{MANIFEST}: member {index}"
    if manifest["format_version"] >= 2:
        algorithm = record.get("algorithm")
        if algorithm is not None and not isinstance(algorithm, str):
            raise BundleError(f"{label}: 'algorithm' must be a string, got {algorithm!r}")
        if "normalized" in record and not isinstance(record["normalized"], bool):
            raise BundleError(f"{label}: 'normalized' must be true or false")
        if "source" in record and not isinstance(record["source"], dict):
            raise BundleError(f"{label}: 'source' must be an object (file, sha256, algorithm)")
    spec = member_policy_json(manifest, record)
    if spec is None:
        raise BundleError(f"{label}: no policy spec (neither its own 'policy' nor a top-level one)")
    try:
        PolicySpec.from_json(spec)
    except (ValueError, KeyError, TypeError) as exc:
        raise BundleError(f"{label}: {exc}") from exc


def bundle_dir_of(path: str | os.PathLike) -> tuple[Path, str | None]:
    """The bundle a user meant by ``path`` on the command line, and a note when it is not ``path``.

    A run directory of ``seerl train`` (``config.json``, ``snapshots/``) holds its bundle in
    ``RUN_DIR/bundle``: that one is meant (the note says so). A run directory without a bundle is
    a :class:`BundleError` saying how to write one; anything else is returned as given, for
    :func:`read_manifest` to judge.
    """
    root = Path(path)
    if not root.is_dir() or (root / MANIFEST).exists():
        return root, None
    if (root / RUN_BUNDLE / MANIFEST).is_file():
        return root / RUN_BUNDLE, f"{root} is a run directory; using its bundle {root / RUN_BUNDLE}"
    if (root / "config.json").is_file() or (root / "snapshots").is_dir():
        raise BundleError(
            f"{root} is a run directory without a bundle ({root / RUN_BUNDLE} is missing): "
            f"write one with `seerl select {root}`"
        )
    return root, None


def verify_bundle(path: str | os.PathLike) -> dict:
    """Check the version, every file's sha256 and every safetensors header against its file;
    return the manifest. Raises :class:`BundleError`."""
    root = Path(path)
    manifest = read_manifest(root)
    for name, digest in manifest["files"].items():
        file = _safe_member_path(root, name)
        if not name.endswith(ALLOWED_SUFFIXES):
            raise BundleError(
                f"{name}: a bundle holds only safetensors and JSON files (no pickle, no "
                "checkpoints that need code to load)"
            )
        if not file.is_file():
            raise BundleError(f"{name}: listed in the manifest but missing")
        actual = sha256_file(file)
        if actual != digest:
            raise BundleError(
                f"{name}: sha256 mismatch (manifest {str(digest)[:12]}…, file {actual[:12]}…)"
            )
        if name.endswith(".safetensors"):
            read_safetensors_header(file, name)  # its structure against the file's real size
    for record in manifest["members"]:
        name = member_file(int(record["index"]))
        if name not in manifest["files"]:
            raise BundleError(
                f"{name}: member {record['index']} has no weights file in the manifest"
            )
    _check_no_unlisted_files(root, manifest["files"])
    return manifest


def _check_no_unlisted_files(root: Path, files: Mapping[str, str]) -> None:
    """A bundle is its manifest and the files it lists: anything else (a pickle dropped in next
    to the weights, say) is refused rather than silently carried along."""
    listed = {str(PurePosixPath(name)) for name in files} | {MANIFEST}
    for dirpath, dirnames, filenames in os.walk(root):
        for entry in filenames + [d for d in dirnames if (Path(dirpath) / d).is_symlink()]:
            rel = (Path(dirpath) / entry).relative_to(root).as_posix()
            if rel not in listed:
                raise BundleError(
                    f"{rel}: not listed in the manifest; a bundle holds only {MANIFEST} and the "
                    "files it lists"
                )


def _load_safetensors(root: Path, name: str) -> dict[str, Tensor]:
    return load_tensors(_safe_member_path(root, name), name)


def _check_member_fits(root: Path, manifest: dict, record: dict, obs: Space, act: Space) -> None:
    """A member's weights file header against its spec, before anything is allocated."""
    name = member_file(int(record["index"]))
    try:
        spec = PolicySpec.from_json(member_policy_json(manifest, record))
        expected = expected_shapes(spec, obs, act)
    except (ValueError, TypeError) as exc:
        raise BundleError(f"{name}: {exc}") from None
    check_fits(read_safetensors_header(_safe_member_path(root, name), name), expected, name)


def _load_normalization(
    root: Path, manifest: dict, chosen: list[dict], obs: Space
) -> ObsNormalization | None:
    """The chosen members' observation statistics: finite, variances >= 0, one value per
    observation element."""
    if not manifest.get("normalization"):
        return None
    if NORMALIZATION not in manifest["files"]:
        raise BundleError(f"{NORMALIZATION}: the manifest asks for normalisation but lists no file")
    stats = _load_safetensors(root, NORMALIZATION)
    # Format 2: a member trained without normalisation says so ("normalized": false).
    active = tuple(
        manifest["format_version"] < 2 or r.get("normalized", True) is not False for r in chosen
    )
    size = obs_dim(obs)
    rows: dict[int, tuple[Tensor, Tensor]] = {}
    for k, record in enumerate(chosen):
        if not active[k]:
            continue
        keys = (f"member-{int(record['index'])}.mean", f"member-{int(record['index'])}.var")
        absent = [key for key in keys if key not in stats]
        if absent:
            raise BundleError(f"{NORMALIZATION}: no statistics for {absent}")
        for key in keys:
            if tuple(stats[key].shape) != (size,) or not stats[key].is_floating_point():
                raise BundleError(
                    f"{NORMALIZATION}: {key!r} is {str(stats[key].dtype)[6:]} of shape "
                    f"{tuple(stats[key].shape)}; expected ({size},) floats ({', '.join(FLOAT_DTYPES)}), "
                    "one per observation element"
                )
        mean, var = stats[keys[0]].float(), stats[keys[1]].float()
        if bool((var < 0).any()):
            raise BundleError(f"{NORMALIZATION}: {keys[1]!r} has negative variances")
        rows[k] = (mean, var)
    if not rows:
        return None
    # Members that do not normalise get unused placeholder rows (ObsNormalization.active).
    placeholder = (torch.zeros(size), torch.ones(size))
    pairs = [rows.get(k, placeholder) for k in range(len(chosen))]
    params = manifest["normalization"]
    try:
        clip, epsilon = float(params.get("clip_obs", 10.0)), float(params.get("epsilon", 1e-8))
    except (AttributeError, TypeError, ValueError):
        raise BundleError(
            f"{MANIFEST}: 'normalization' needs numbers clip_obs and epsilon"
        ) from None
    return ObsNormalization(
        torch.stack([p[0] for p in pairs]),
        torch.stack([p[1] for p in pairs]),
        clip,
        epsilon,
        None if all(active) else active,
    )


def default_member_set(manifest: Mapping[str, Any]) -> set[int]:
    """The manifest's ``default_members`` (the decision's), as a set; empty when absent."""
    value = manifest.get("default_members")
    if value is None:
        return set()
    if not isinstance(value, list) or not all(
        isinstance(i, int) and not isinstance(i, bool) for i in value
    ):
        raise BundleError(f"{MANIFEST}: 'default_members' must be a list of member indices")
    return set(value)


def load_bundle(path: str | os.PathLike, members: str | Iterable[int] = "selected") -> Bundle:
    """Verify and load a bundle.

    ``members``: ``"selected"`` (the selection's members and the decision's ``default_members``;
    all when none is marked), ``"all"``, or an iterable of snapshot indices. Before any tensor is
    allocated, each member's weights file header is checked against its spec (names, shapes,
    dtypes, and no spec larger than the file); then every tensor loaded must be finite.
    """
    root = Path(path)
    manifest = verify_bundle(root)
    records = manifest["members"]
    if members == "all":
        chosen = list(records)
    elif members == "selected":
        # the decision's members too: the default answer may be one snapshot the QP left out
        default = default_member_set(manifest)
        chosen = [r for r in records if r.get("selected") or int(r["index"]) in default] or list(
            records
        )
    else:
        wanted = [int(i) for i in members]
        by_index = {int(r["index"]): r for r in records}
        unknown = [i for i in wanted if i not in by_index]
        if unknown:
            raise BundleError(f"unknown members {unknown}; the bundle has {sorted(by_index)}")
        chosen = [by_index[i] for i in wanted]
    if not chosen:
        raise BundleError("no members to load")
    obs_space = space_from_json(manifest["observation_space"])
    action_space = space_from_json(manifest["action_space"])
    for record in chosen:
        _check_member_fits(root, manifest, record, obs_space, action_space)
    tensors = [_load_safetensors(root, member_file(int(r["index"]))) for r in chosen]
    normalization = _load_normalization(root, manifest, chosen, obs_space)
    selection = read_json(root / SELECTION, SELECTION) if SELECTION in manifest["files"] else None
    try:
        return Bundle(root, manifest, chosen, tensors, normalization, selection)
    except ValueError as exc:  # names and shapes were checked; what is left is the spec itself
        raise BundleError(f"{MANIFEST}: {exc}") from exc
