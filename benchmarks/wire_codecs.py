"""The wire codecs, side by side in one run: ``seerl.wire`` (msgspec) against the standard library's
``json`` with ``msgpack``-python, the pair the server and the clients wrote by hand before.

    .venv/bin/python benchmarks/wire_codecs.py [--out benchmarks/results/wire_codecs.json]

Cases, each the median of 7 repeats on one thread (ratios, not absolute times, carry over):
- decode a Pendulum /act request (one observation, a strategy, a seed), JSON and msgpack;
- decode a batch of 64 Pendulum observations, JSON (nested lists) and msgpack (one ndarray map);
- decode a (4, 84, 84) uint8 Atari frame as an ndarray map (msgpack);
- encode a discrete /act answer and a batch-64 continuous answer (numpy arrays).
Both sides make the same Python values (checked before timing), arrays as numpy for msgpack.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import msgpack
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from serve_micro import time_us  # noqa: E402

from seerl.arrays import array_from_map, array_to_map, is_array_map  # noqa: E402
from seerl.atomic import write_json_atomic  # noqa: E402
from seerl.wire import JSON, MSGPACK, decode_object, encode  # noqa: E402

# --- the standard-library pair, as the server and clients wrote it before


def _hook(obj: dict):
    return array_from_map(obj) if is_array_map(obj) else obj


def _default(value):
    if isinstance(value, np.ndarray):
        return array_to_map(value)
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(type(value).__name__)


def _plain(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(type(value).__name__)


def stdlib_decode(body: bytes, codec: str):
    if codec == MSGPACK:
        return msgpack.unpackb(body, raw=False, object_hook=_hook, strict_map_key=True)
    return json.loads(body)


def stdlib_encode(payload, codec: str) -> bytes:
    if codec == MSGPACK:
        return msgpack.packb(payload, default=_default, use_bin_type=True)
    return json.dumps(payload, default=_plain, separators=(",", ":"), allow_nan=False).encode()


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return bool(np.array_equal(np.asarray(a), np.asarray(b)))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def cases() -> dict[str, tuple[str, object, str, int]]:
    """name -> (decode | encode, payload, codec, iterations)."""
    rng = np.random.default_rng(0)
    one = {"observation": [0.6, -0.8, 0.3], "strategy": "average", "seed": 7}
    batch = rng.normal(size=(64, 3)).astype(np.float32)
    frame = rng.integers(0, 256, (4, 84, 84), dtype=np.uint8)
    discrete = {"action": 3, "agreement": 1.0, "strategy": "majority_vote", "members": [0, 2, 4],
                "bundle": "cartpole-a2c-0123456789ab"}  # fmt: skip
    continuous = {"actions": rng.normal(size=(64, 1)).astype(np.float32),
                  "agreement": rng.random(64), "strategy": "average", "members": [1, 2, 4],
                  "bundle": "pendulum-sac-0123456789ab"}  # fmt: skip
    return {
        "decode /act, one observation, JSON": ("decode", one, JSON, 20_000),
        "decode /act, one observation, msgpack": ("decode", one, MSGPACK, 20_000),
        "decode /act, batch of 64, JSON": ("decode", {"observations": batch.tolist()}, JSON, 5_000),
        "decode /act, batch of 64, msgpack": ("decode", {"observations": batch}, MSGPACK, 20_000),
        "decode /act, Atari frame, msgpack": ("decode", {"observation": frame}, MSGPACK, 20_000),
        "encode answer, discrete, JSON": ("encode", discrete, JSON, 20_000),
        "encode answer, discrete, msgpack": ("encode", discrete, MSGPACK, 20_000),
        "encode answer, batch of 64, JSON": ("encode", continuous, JSON, 5_000),
        "encode answer, batch of 64, msgpack": ("encode", continuous, MSGPACK, 20_000),
    }


def run(scale: float = 1.0) -> dict:
    rows = {}
    for name, (kind, payload, codec, iters) in cases().items():
        n = max(10, int(iters * scale))
        if kind == "decode":
            body = stdlib_encode(payload, codec)
            ours = decode_object(body, codec)
            assert _same(ours, stdlib_decode(body, codec)), name
            before = time_us(lambda b=body, c=codec: stdlib_decode(b, c), n)
            after = time_us(lambda b=body, c=codec: decode_object(b, c), n)
        else:
            assert _same(stdlib_decode(encode(payload, codec), codec),
                         stdlib_decode(stdlib_encode(payload, codec), codec)), name  # fmt: skip
            before = time_us(lambda p=payload, c=codec: stdlib_encode(p, c), n)
            after = time_us(lambda p=payload, c=codec: encode(p, c), n)
        rows[name] = {"stdlib_us": before, "msgspec_us": after, "speedup": before / after}
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=HERE / "results" / "wire_codecs.json")
    parser.add_argument("--scale", type=float, default=1.0, help="iterations x this (quick: 0.05)")
    args = parser.parse_args(argv)
    started = time.perf_counter()
    rows = run(args.scale)
    print("| case | json + msgpack-python µs | seerl.wire (msgspec) µs | speed-up |")
    print("|---|---:|---:|---:|")
    for name, r in rows.items():
        print(f"| {name} | {r['stdlib_us']:.1f} | {r['msgspec_us']:.1f} | {r['speedup']:.2f}× |")
    import msgspec

    write_json_atomic(
        args.out,
        {
            "cases": rows,
            "versions": {"msgspec": msgspec.__version__, "msgpack": msgpack.version},
            "wall_s": time.perf_counter() - started,
        },
    )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
