"""Reading a bundle's files without trusting them: JSON, safetensors headers, tensors.

Every reader here refuses what it cannot vouch for with a one-line :class:`BundleError` that
names the file, before anything is allocated from what the file claims:

- JSON (``manifest.json``, ``selection.json``, safetensors headers) is read with a size limit
  and a nesting limit, and ``NaN``/``Infinity`` (not JSON numbers) are refused;
- a safetensors header is checked entry by entry (dtype, shape, byte range) against the file's
  real size, so a header that claims 2^40 bytes or tensors the data section does not hold is
  refused by reading the header alone;
- :func:`check_fits` compares a header with the shapes a policy spec needs
  (``seerl.policies.expected_shapes``) before any network is built, and a spec that needs more
  parameters than the file can hold is refused as such, not by an allocation failure;
- :func:`load_tensors` refuses any tensor that holds NaN or Inf.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load as safetensors_load
from torch import Tensor

MAX_JSON_BYTES = 64 * 1024 * 1024  # a manifest or selection file past this is not ours
# A manifest nests about six levels deep (members -> record -> source -> vecnormalize); far
# past this is a hostile file, and Python's JSON parser would give up with a RecursionError.
MAX_JSON_DEPTH = 64
MAX_HEADER_BYTES = 16 * 1024 * 1024  # a safetensors header (JSON) past this is not ours
# Bytes per element of every safetensors dtype; weights and statistics must be floating point.
SAFETENSORS_DTYPES = {
    "BOOL": 1,
    "U8": 1,
    "I8": 1,
    "F8_E5M2": 1,
    "F8_E4M3": 1,
    "I16": 2,
    "U16": 2,
    "F16": 2,
    "BF16": 2,
    "I32": 4,
    "U32": 4,
    "F32": 4,
    "I64": 8,
    "U64": 8,
    "F64": 8,
}
FLOAT_DTYPES = ("F32", "F16", "BF16", "F64")  # read as float32 by the loader
SMALLEST_FLOAT_BYTES = min(SAFETENSORS_DTYPES[d] for d in FLOAT_DTYPES)


class BundleError(ValueError):
    """A bundle that cannot be trusted or does not fit: the message names the file and the reason."""


# --- JSON ----------------------------------------------------------------------------------------


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a JSON number")


def _check_depth(value: Any, label: str) -> None:
    """Walk the parsed value without recursion; refuse nesting past :data:`MAX_JSON_DEPTH`."""
    stack: list[tuple[Any, int]] = [(value, 1)]
    while stack:
        node, depth = stack.pop()
        children = node.values() if isinstance(node, dict) else node
        if depth > MAX_JSON_DEPTH:
            raise BundleError(f"{label}: nested deeper than {MAX_JSON_DEPTH} levels")
        stack.extend((c, depth + 1) for c in children if isinstance(c, (dict, list)))


def parse_json(data: bytes, label: str) -> Any:
    """JSON bytes -> value, nested at most :data:`MAX_JSON_DEPTH` deep; BundleError otherwise."""
    try:
        value = json.loads(data, parse_constant=_no_constant)
    except RecursionError:  # the parser's own limit, met far past ours
        raise BundleError(f"{label}: nested deeper than {MAX_JSON_DEPTH} levels") from None
    except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError, NaN/Infinity
        raise BundleError(f"{label}: not valid JSON ({exc})") from None
    if isinstance(value, (dict, list)):
        _check_depth(value, label)
    return value


def read_json(path: Path, label: str) -> Any:
    """A JSON file of a bundle, at most :data:`MAX_JSON_BYTES` long (see :func:`parse_json`)."""
    if not path.is_file():
        raise BundleError(f"{label}: missing ({path})")
    if path.stat().st_size > MAX_JSON_BYTES:
        raise BundleError(f"{label}: larger than {MAX_JSON_BYTES} bytes")
    return parse_json(path.read_bytes(), label)


# --- safetensors ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class TensorEntry:
    """One tensor as a safetensors header describes it."""

    dtype: str
    shape: tuple[int, ...]


@dataclass(frozen=True)
class SafetensorsHeader:
    """A safetensors file's header, checked against the file: every entry's bytes lie in the
    data section, which the entries cover exactly (what the safetensors library requires)."""

    tensors: dict[str, TensorEntry]
    data_bytes: int  # size of the data section (the file less the header)


def _file_kind(head: bytes) -> str:
    return "a pickle" if head[:1] == b"\x80" else "a zip" if head[:2] == b"PK" else "other data"


def _dims(value: Any) -> tuple[int, ...] | None:
    if not isinstance(value, list) or not all(
        isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in value
    ):
        return None
    return tuple(value)


def read_safetensors_header(file: Path, name: str) -> SafetensorsHeader:
    """Read and check the header of the safetensors file ``file`` (called ``name`` in messages).

    The format: the header's length (u64 LE), the header (JSON: tensor name -> dtype, shape,
    data_offsets; an optional ``__metadata__`` of strings), then the data. A pickle or a zip under
    a ``.safetensors`` name is refused by name (tests/reliability/bad_bundles.py).
    """
    size = file.stat().st_size
    with open(file, "rb") as fh:
        head = fh.read(9)
        if len(head) < 9 or head[8:9] != b"{":
            raise BundleError(f"{name}: not a safetensors file (it holds {_file_kind(head)})")
        length = int.from_bytes(head[:8], "little")
        if length > size - 8:
            raise BundleError(
                f"{name}: not a safetensors file: its header claims {length} bytes, the whole "
                f"file has {size}"
            )
        if length > MAX_HEADER_BYTES:
            raise BundleError(
                f"{name}: a safetensors header of {length} bytes; at most {MAX_HEADER_BYTES}"
            )
        raw = head[8:] + fh.read(length - 1)
    header = parse_json(raw, f"{name}: safetensors header")
    if not isinstance(header, dict):
        raise BundleError(f"{name}: the safetensors header is not a JSON object")
    data_bytes = size - 8 - length
    tensors: dict[str, TensorEntry] = {}
    ranges: list[tuple[int, int, str]] = []
    for key, entry in header.items():
        if key == "__metadata__":
            if not isinstance(entry, dict) or not all(isinstance(v, str) for v in entry.values()):
                raise BundleError(f"{name}: __metadata__ must map names to strings")
            continue
        where = f"{name}: tensor {key!r}"
        if not isinstance(entry, dict):
            raise BundleError(f"{where}: expected an object with dtype, shape and data_offsets")
        dtype, shape, offsets = (
            entry.get("dtype"),
            _dims(entry.get("shape")),
            entry.get("data_offsets"),
        )
        if dtype not in SAFETENSORS_DTYPES:
            raise BundleError(f"{where}: unknown dtype {dtype!r}")
        if shape is None:
            raise BundleError(f"{where}: shape must be a list of non-negative integers")
        span = _dims(offsets)
        if span is None or len(span) != 2 or not span[0] <= span[1] <= data_bytes:
            raise BundleError(
                f"{where}: data_offsets {offsets!r} do not lie in the {data_bytes} bytes of data"
            )
        if span[1] - span[0] != math.prod(shape) * SAFETENSORS_DTYPES[dtype]:
            raise BundleError(
                f"{where}: {span[1] - span[0]} bytes for shape {list(shape)} of {dtype}"
            )
        tensors[key] = TensorEntry(dtype, shape)
        ranges.append((span[0], span[1], key))
    covered = 0
    for begin, end, key in sorted(ranges):
        if begin != covered:
            raise BundleError(f"{name}: tensor {key!r}'s bytes overlap another's or leave a gap")
        covered = end
    if covered != data_bytes:
        raise BundleError(
            f"{name}: the tensors cover {covered} of the {data_bytes} bytes of data after the "
            "header"
        )
    return SafetensorsHeader(tensors, data_bytes)


def check_fits(header: SafetensorsHeader, expected: dict[str, tuple[int, ...]], name: str) -> None:
    """A weights file's header against the shapes a policy spec needs, before any allocation.

    A spec whose tensors need more bytes than the file holds (a width of 10^7 on a file of 18 kB)
    is refused as such; then names, shapes and dtypes must match exactly.
    """
    needed = sum(math.prod(shape) for shape in expected.values())
    if needed * SMALLEST_FLOAT_BYTES > header.data_bytes:
        raise BundleError(
            f"{name}: the policy spec needs {needed:,} parameters (at least "
            f"{needed * SMALLEST_FLOAT_BYTES:,} bytes), more than the file's {header.data_bytes:,} "
            "bytes of tensors hold: a width or depth its weights do not back"
        )
    missing = sorted(set(expected) - set(header.tensors))
    unexpected = sorted(set(header.tensors) - set(expected))
    if missing or unexpected:
        raise BundleError(
            f"{name}: member weights do not fit the policy spec: missing {missing}, "
            f"unexpected {unexpected}"
        )
    for key, shape in expected.items():
        entry = header.tensors[key]
        if entry.shape != shape:
            raise BundleError(
                f"{name}: tensor {key!r} has shape {entry.shape}, the spec expects {shape}"
            )
        if entry.dtype not in FLOAT_DTYPES:
            raise BundleError(
                f"{name}: tensor {key!r} is {entry.dtype}; weights are floating point "
                f"({', '.join(FLOAT_DTYPES)})"
            )


def check_finite(tensors: dict[str, Tensor], name: str) -> None:
    """Refuse a file whose tensors hold NaN or Inf (as float32, the values that will serve)."""
    for key in sorted(tensors):  # the first bad one by name: the same message every time
        values = tensors[key].float()
        if not bool(torch.isfinite(values).all()):
            nan, inf = int(torch.isnan(values).sum()), int(torch.isinf(values).sum())
            raise BundleError(
                f"{name}: tensor {key!r} is not finite ({nan} NaN and {inf} Inf of "
                f"{values.numel()} values)"
            )


def load_tensors(file: Path, name: str) -> dict[str, Tensor]:
    """Every tensor of a (header-checked) safetensors file; refused unless all are finite."""
    try:
        tensors = safetensors_load(file.read_bytes())
    except Exception as exc:  # safetensors raises its own error types
        raise BundleError(f"{name}: not a valid safetensors file ({exc})") from exc
    check_finite(tensors, name)
    return tensors
