"""Micro-benchmarks of the serving path, used by ``serve_bench.py``: the stacked forward alone
(loop vs ``torch.func.vmap`` vs ``baddbmm``) and the codecs on an Atari-sized observation."""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from seerl.arrays import array_to_map
from seerl.bundle import load_bundle
from seerl.policies import build_member
from seerl.wire import JSON, MSGPACK, decode_object, encode

PENDULUM_OBS = [0.6, -0.8, 0.3]


def time_us(fn, iters: int, repeats: int = 7) -> float:
    for _ in range(max(10, iters // 10)):
        fn()
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(iters):
            fn()
        runs.append((time.perf_counter() - t0) / iters * 1e6)
    return statistics.median(runs)


def _cold_us(fn, iters: int = 500) -> float:
    """Median time of ``fn`` right after reading 16 MB (weights and code out of the caches, as
    between two requests of a server that does other work in between)."""
    junk = np.ones(4_000_000, dtype=np.float32)
    times = []
    for _ in range(iters):
        junk.sum()
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e6)
    return statistics.median(times)


def stacked_forward_micro(bundle: Path) -> dict:
    """Batch 1, five 256x256 MLPs: loop over members vs torch.func.vmap vs baddbmm (ours)."""
    from torch.func import functional_call, stack_module_state

    torch.set_num_threads(1)
    b = load_bundle(bundle)
    ensemble = b.ensemble()
    members = [
        build_member(spec, b.observation_space, b.action_space, tensors)
        for spec, tensors in zip(b.specs, b.read_member_weights(), strict=True)
    ]
    obs = torch.as_tensor([PENDULUM_OBS], dtype=torch.float32)
    params, buffers = stack_module_state(members)
    base = members[0]

    def one(p, bu, x):
        return functional_call(base, (p, bu), (x,)).action

    vmapped = torch.func.vmap(one, in_dims=(0, 0, None))
    with torch.inference_mode():
        loop_out = torch.stack([m(obs).action for m in members])
        torch.testing.assert_close(vmapped(params, buffers, obs), loop_out)
        torch.testing.assert_close(ensemble(obs).action, loop_out, atol=1e-5, rtol=1e-5)
        result = {
            "loop_us": time_us(lambda: [m(obs) for m in members], 2000),
            "vmap_us": time_us(lambda: vmapped(params, buffers, obs), 2000),
            "baddbmm_us": time_us(lambda: ensemble(obs), 2000),
            "one_member_us": time_us(lambda: members[0](obs), 2000),
            "baddbmm_cold_cache_us": _cold_us(lambda: ensemble(obs)),
        }
    return result


def codec_micro(bundle: Path) -> dict:
    """One (4, 84, 84) uint8 observation: client encode + server decode and validate, per codec."""
    from server.act import parse_act
    from server.runtime import load as load_runtime

    loaded = load_runtime(bundle)
    obs = np.random.default_rng(0).integers(0, 256, size=(4, 84, 84), dtype=np.uint8)
    import msgpack

    def via_json() -> None:
        body = json.dumps({"observation": obs.tolist()}).encode()
        parse_act(decode_object(body, JSON), loaded, max_batch=1024)

    def via_msgpack() -> None:
        body = msgpack.packb({"observation": array_to_map(obs)}, use_bin_type=True)
        parse_act(decode_object(body, MSGPACK), loaded, max_batch=1024)

    json_bytes = len(json.dumps({"observation": obs.tolist()}))
    mp_bytes = len(msgpack.packb({"observation": array_to_map(obs)}, use_bin_type=True))
    reply = {
        "action": 3,
        "agreement": 1.0,
        "strategy": "majority_vote",
        "members": [0],
        "bundle": "x",
    }
    return {
        "json_us": time_us(via_json, 30),
        "msgpack_us": time_us(via_msgpack, 300),
        "json_bytes": json_bytes,
        "msgpack_bytes": mp_bytes,
        "reply_json_us": time_us(lambda: encode(reply, JSON), 3000),
        "reply_msgpack_us": time_us(lambda: encode(reply, MSGPACK), 3000),
    }
