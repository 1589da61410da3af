"""The untrusted reads of a bundle (seerl/bundle_read.py): JSON limits, safetensors headers checked
against the spec before anything is allocated, finite tensors. The hostile bundles themselves are
in tests/reliability/bad_bundles.py; these are the pieces, one at a time."""

from __future__ import annotations

import hashlib
import json
import re

import pytest
import torch
from safetensors.torch import load_file, save, save_file

from seerl.bundle import BundleError, load_bundle
from seerl.bundle_read import (
    MAX_JSON_DEPTH,
    check_fits,
    parse_json,
    read_safetensors_header,
)
from seerl.policies import MemberPolicy, PolicySpec, expected_shapes
from seerl.policies.heads import MAX_LAYERS, layer_widths
from seerl.spaces import space_from_json
from tests.factories import HEAD_CASES, make_bundle


def _nested(depth: int) -> bytes:
    return ("[" * depth + "]" * depth).encode()


def test_json_nesting_up_to_the_limit_parses_and_past_it_is_refused():
    assert parse_json(_nested(MAX_JSON_DEPTH), "x.json") is not None
    with pytest.raises(BundleError, match=f"^x.json: nested deeper than {MAX_JSON_DEPTH} levels$"):
        parse_json(_nested(MAX_JSON_DEPTH + 1), "x.json")
    # Far past Python's own recursion limit: still one line, not a RecursionError.
    with pytest.raises(BundleError, match="nested deeper") as refused:
        parse_json(_nested(200_000), "x.json")
    assert refused.value.__cause__ is None and "\n" not in str(refused.value)
    deep_object = b'{"a":' * 100 + b"1" + b"}" * 100
    with pytest.raises(BundleError, match="nested deeper"):
        parse_json(deep_object, "x.json")


@pytest.mark.parametrize("constant", ["NaN", "Infinity", "-Infinity"])
def test_json_without_numbers_json_does_not_have(constant):
    with pytest.raises(BundleError, match=f"not valid JSON \\({constant} is not a JSON number\\)"):
        parse_json(f'{{"weight": {constant}}}'.encode(), "manifest.json")


@pytest.mark.parametrize(
    "data", [b"{not json", b"\xff\xfe\x00", b'{"a": 1} trailing'], ids=["syntax", "bytes", "tail"]
)
def test_bad_json_is_one_line(data):
    with pytest.raises(BundleError, match=r"^manifest\.json: not valid JSON") as refused:
        parse_json(data, "manifest.json")
    assert "\n" not in str(refused.value)


@pytest.mark.parametrize("case", sorted(HEAD_CASES))
def test_expected_shapes_are_the_networks_state_dict(case):
    """The arithmetic the loader checks headers against is what MemberPolicy allocates."""
    spec_json, obs_space, action_space = HEAD_CASES[case]
    spec = PolicySpec.from_json(spec_json)
    policy = MemberPolicy(spec, obs_space, action_space)
    assert expected_shapes(spec, obs_space, action_space) == {
        k: tuple(v.shape) for k, v in policy.state_dict().items()
    }


def test_a_spec_larger_than_its_file_is_refused_before_any_network_is_built(tmp_path, monkeypatch):
    path = make_bundle(tmp_path / "b", "categorical")
    manifest = json.loads((path / "manifest.json").read_text())
    manifest["policy"]["trunk"]["hidden"] = [10**7, 16]
    (path / "manifest.json").write_text(json.dumps(manifest))
    built = []
    original = MemberPolicy.__init__

    def spy(self, *args, **kwargs):
        built.append(args)
        original(self, *args, **kwargs)

    monkeypatch.setattr(MemberPolicy, "__init__", spy)
    with pytest.raises(BundleError, match=r"member-2\.safetensors: the policy spec needs") as exc:
        load_bundle(path)
    assert "a width or depth its weights do not back" in str(exc.value)
    assert built == []  # refused from the header alone
    manifest["policy"]["trunk"]["hidden"] = [16, 16]  # the spec the file was written for
    (path / "manifest.json").write_text(json.dumps(manifest))
    assert load_bundle(path).member_indices == [2, 3, 4] and len(built) == 3


def test_header_misfits_name_the_tensor(tmp_path):
    spec_json, obs_space, action_space = HEAD_CASES["categorical"]
    expected = expected_shapes(PolicySpec.from_json(spec_json), obs_space, action_space)
    tensors = {k: torch.zeros(shape) for k, shape in expected.items()}

    def header_of(ts):
        file = tmp_path / "w.safetensors"
        save_file(ts, file)
        return read_safetensors_header(file, "w.safetensors")

    check_fits(header_of(tensors), expected, "w.safetensors")  # the right file fits
    misfits = {
        "shape": ({**tensors, "trunk.1.weight": torch.zeros(16, 17)}, "has shape (16, 17)"),
        "missing": (
            {k: v for k, v in tensors.items() if k != "head.logits.bias"},
            "missing ['head.logits.bias']",
        ),
        "extra": ({**tensors, "extra": torch.zeros(1)}, "unexpected ['extra']"),
        "dtype": ({**tensors, "trunk.0.bias": torch.zeros(16, dtype=torch.int32)}, "is I32"),
    }
    for ts, message in misfits.values():
        with pytest.raises(BundleError, match=rf"^w\.safetensors: .*{re.escape(message)}"):
            check_fits(header_of(ts), expected, "w.safetensors")


def _safetensors(header: dict, data: bytes) -> bytes:
    raw = json.dumps(header).encode()
    return len(raw).to_bytes(8, "little") + raw + data


@pytest.mark.parametrize(
    ("header", "data", "message"),
    [
        ({"a": {"dtype": "F32", "shape": [2], "data_offsets": [0, 8]}}, b"\0" * 8, None),
        ({"a": {"dtype": "F32", "shape": [2], "data_offsets": [0, 8]}}, b"\0" * 4, "do not lie"),
        ({"a": {"dtype": "F32", "shape": [3], "data_offsets": [0, 8]}}, b"\0" * 8, "8 bytes for"),
        ({"a": {"dtype": "X9", "shape": [2], "data_offsets": [0, 8]}}, b"\0" * 8, "unknown dtype"),
        ({"a": {"dtype": "F32", "shape": [-2], "data_offsets": [0, 8]}}, b"\0" * 8, "non-negative"),
        ({"a": {"dtype": "F32", "shape": [1], "data_offsets": [0, 4]}}, b"\0" * 8, "cover 4 of"),
        (
            {
                "a": {"dtype": "F32", "shape": [2], "data_offsets": [0, 8]},
                "b": {"dtype": "F32", "shape": [2], "data_offsets": [4, 12]},
            },
            b"\0" * 12,
            "overlap",
        ),
        ({"a": [1, 2]}, b"", "expected an object"),
        ({"__metadata__": {"k": 1}}, b"", "__metadata__"),
    ],
    ids=["valid", "short", "size", "dtype", "negative", "gap", "overlap", "entry", "metadata"],
)
def test_safetensors_headers_are_checked_against_the_file(tmp_path, header, data, message):
    file = tmp_path / "w.safetensors"
    file.write_bytes(_safetensors(header, data))
    if message is None:
        assert read_safetensors_header(file, "w").tensors["a"].shape == (2,)
        return
    with pytest.raises(BundleError, match=message):
        read_safetensors_header(file, "w")


def test_real_safetensors_files_pass_the_header_check(tmp_path):
    """What the safetensors library writes (padded headers, metadata) is read as it is."""
    tensors = {"b": torch.zeros(3, dtype=torch.float16), "a": torch.ones(2, 5), "c": torch.zeros(0)}
    file = tmp_path / "w.safetensors"
    file.write_bytes(save(tensors, metadata={"member": "3"}))
    header = read_safetensors_header(file, "w")
    assert {k: (e.dtype, e.shape) for k, e in header.tensors.items()} == {
        "a": ("F32", (2, 5)),
        "b": ("F16", (3,)),
        "c": ("F32", (0,)),
    }


def _rewrite(path, name: str, tensors: dict) -> None:
    save_file(tensors, path / name)
    manifest = json.loads((path / "manifest.json").read_text())
    manifest["files"][name] = hashlib.sha256((path / name).read_bytes()).hexdigest()
    (path / "manifest.json").write_text(json.dumps(manifest))


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        (
            "member-3.mean",
            lambda t: torch.full_like(t, float("nan")),
            "'member-3.mean' is not finite",
        ),
        ("member-3.var", lambda t: -t, "'member-3.var' has negative variances"),
        ("member-3.var", lambda t: t[:2], r"expected \(5,\) floats"),
    ],
    ids=["nan-mean", "negative-var", "wrong-shape"],
)
def test_normalization_statistics_are_checked(tmp_path, key, value, message):
    path = make_bundle(tmp_path / "b", "gaussian", normalize=True)
    stats = load_file(path / "normalization.safetensors")
    _rewrite(path, "normalization.safetensors", {**stats, key: value(stats[key]).contiguous()})
    with pytest.raises(BundleError, match=f"normalization.safetensors: .*{message}"):
        load_bundle(path)


def test_weights_stored_as_float64_must_stay_finite_as_float32(tmp_path):
    """Served weights are float32: a float64 value past its range would become Inf."""
    path = make_bundle(tmp_path / "b", "categorical")
    name = "policies/member-3.safetensors"
    tensors = {k: v.double() for k, v in load_file(path / name).items()}
    _rewrite(path, name, tensors)
    assert load_bundle(path).member_indices == [2, 3, 4]  # float64 is read as float32
    tensors["head.logits.bias"][0] = 1e300
    _rewrite(path, name, tensors)
    with pytest.raises(BundleError, match=r"'head\.logits\.bias' is not finite \(0 NaN and 1 Inf"):
        load_bundle(path)


@pytest.mark.parametrize(
    ("widths", "message"),
    [
        ([64, 0], "must be a positive integer, got 0"),
        ([64, -3], "got -3"),
        ([True], "got True"),
        ([1.5], "got 1.5"),
        ("64", "must be a list"),
        ([1] * (MAX_LAYERS + 1), f"at most {MAX_LAYERS}"),
    ],
)
def test_layer_widths_are_bounded(widths, message):
    with pytest.raises(ValueError, match=message):
        layer_widths(widths, "trunk hidden")
    with pytest.raises(ValueError, match=message):
        PolicySpec.from_json({"trunk": {"hidden": widths}, "head": {"type": "categorical"}})


@pytest.mark.parametrize(
    ("space", "message"),
    [
        ({"type": "box", "shape": [10**6, 10**6], "low": 0, "high": 1}, "at most 4194304"),
        ({"type": "box", "shape": [3, 0], "low": 0, "high": 1}, "dimensions >= 1"),
        ({"type": "box", "shape": [-1], "low": 0, "high": 1}, "dimensions >= 1"),
    ],
)
def test_spaces_are_bounded_before_their_bounds_are_built(space, message):
    with pytest.raises(ValueError, match=message):
        space_from_json(space)
