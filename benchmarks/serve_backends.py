"""The server's two forwards side by side (``serve_bench.py --backends``): torch vs ONNX Runtime.

For 1 and 5 SAC members (256x256 MLPs, Pendulum-sized observations), batch 1 and 32, 1 and 16
connections, a real ``seerl serve --backend torch`` and ``--backend onnx`` each answer /act; the
scenarios are interleaved over repeats (the backend order alternating per repeat) and reported as
medians. The forward alone is timed in process too (``ServedEnsemble.forward`` vs the ONNX one),
with less noise than a whole request. Both servers' answers are checked equal first. Writes
``benchmarks/results/serve_backends.json``.
"""

from __future__ import annotations

import asyncio
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import onnxruntime
import torch

from seerl.atomic import write_json_atomic

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
from loadgen import Server, http_request, load, one_request, process_cpu_s  # noqa: E402
from make_readme import backends_table  # noqa: E402

RESULTS = REPO / "benchmarks" / "results" / "serve_backends.json"
BACKENDS = ("torch", "onnx")
MEMBERS = (1, 5)
BATCHES = (1, 32)
CONNECTIONS = (1, 16)


def _body(batch: int) -> bytes:
    rng = np.random.default_rng(batch)
    obs = rng.uniform(-1, 1, size=(batch, 3)).round(4)
    key = "observation" if batch == 1 else "observations"
    return json.dumps({key: obs[0].tolist() if batch == 1 else obs.tolist()}).encode()


def forward_micro(bundle: Path) -> dict:
    """Median µs of the fused forward alone, torch vs ONNX Runtime, batch 1 and 32 (1 thread)."""
    from seerl.graph.onnx_policy import OnnxForward
    from seerl.served import ServedEnsemble

    torch.set_num_threads(1)
    served = ServedEnsemble.load(bundle)
    t0 = time.perf_counter()
    onnx = OnnxForward(served.ensemble)  # what --backend onnx adds to every load and reload
    out = {"onnx_export_s": time.perf_counter() - t0}
    for batch in BATCHES:
        obs = np.random.default_rng(0).uniform(-1, 1, size=(batch, 3)).astype(np.float32)
        for name, fn in (("torch", served.forward), ("onnx", onnx)):
            for _ in range(200):
                fn(obs)
            runs = []
            for _ in range(7):
                t0 = time.perf_counter()
                for _ in range(500):
                    fn(obs)
                runs.append((time.perf_counter() - t0) / 500 * 1e6)
            out[f"{name}_b{batch}_us"] = statistics.median(runs)
    return out


def run(art: dict[str, Path], ours, duration: float, repeats: int) -> dict:
    """The comparison; ``art`` holds the sac1/sac5 bundles, ``ours`` builds a serve command."""
    t_start = time.monotonic()
    load_before = os.getloadavg()
    servers = {
        f"{b}{m}": Server(f"{b}{m}", ours(art[f"sac{m}"], "--backend", b))
        for b in BACKENDS
        for m in MEMBERS
    }
    runs: dict[str, list[dict]] = {}
    try:
        for s in servers.values():
            s.wait_ready(timeout=180)
        max_diff = 0.0
        for m in MEMBERS:
            for batch in BATCHES:
                request = http_request("POST", "/act", _body(batch))
                answers = [
                    json.loads(asyncio.run(one_request(servers[f"{b}{m}"].port, request))[1])
                    for b in BACKENDS
                ]
                key = "action" if batch == 1 else "actions"
                diff = np.abs(np.asarray(answers[0][key]) - np.asarray(answers[1][key])).max()
                max_diff = max(max_diff, float(diff))
        print(f"backends ready; max |action difference| torch vs onnx = {max_diff:.2e}", flush=True)
        configs = [(m, batch, c) for m in MEMBERS for batch in BATCHES for c in CONNECTIONS]
        for r in range(repeats):
            order = BACKENDS if r % 2 == 0 else BACKENDS[::-1]
            for m, batch, conns in configs:
                request = http_request("POST", "/act", _body(batch))
                for b in order:
                    server = servers[f"{b}{m}"]
                    cpu_before = process_cpu_s(server.proc.pid)
                    result = load(server.port, request, conns, duration)
                    result["server_cpu_us_per_request"] = (
                        1e6 * (process_cpu_s(server.proc.pid) - cpu_before) / max(1, result["sent"])
                    )
                    if set(result["statuses"]) != {200}:
                        raise RuntimeError(f"{b}{m}: unexpected statuses {result['statuses']}")
                    runs.setdefault(f"{b}_m{m}_b{batch}_c{conns}", []).append(result)
            print(
                f"backends: repeat {r + 1}/{repeats} ({time.monotonic() - t_start:.0f} s)",
                flush=True,
            )
    finally:
        for s in servers.values():
            s.stop()
    micro = {f"m{m}": forward_micro(art[f"sac{m}"]) for m in MEMBERS}

    def med(name: str, key: str) -> float:
        return statistics.median(run[key] for run in runs[name])

    scenarios = {
        name: {
            "throughput_rps": med(name, "throughput_rps"),
            "p50_ms": med(name, "p50_ms"),
            "p99_ms": med(name, "p99_ms"),
            "server_cpu_us_per_request": med(name, "server_cpu_us_per_request"),
            "runs": runs[name],
        }
        for name in runs
    }
    ratios = {}
    for m, batch, conns in [(m, b, c) for m in MEMBERS for b in BATCHES for c in CONNECTIONS]:
        tail = f"m{m}_b{batch}_c{conns}"
        t, o = scenarios[f"torch_{tail}"], scenarios[f"onnx_{tail}"]
        ratios[tail] = {
            "throughput_onnx_over_torch": o["throughput_rps"] / t["throughput_rps"],
            "p50_torch_over_onnx": t["p50_ms"] / o["p50_ms"],
            "server_cpu_torch_over_onnx": t["server_cpu_us_per_request"]
            / o["server_cpu_us_per_request"],
        }
    geo = float(np.exp(np.mean([np.log(r["throughput_onnx_over_torch"]) for r in ratios.values()])))
    return {
        "machine": {
            "python": platform.python_version(),
            "torch": torch.__version__,
            "onnxruntime": onnxruntime.__version__,
            "cpus": os.cpu_count(),
            "loadavg_1m_before": load_before[0],
            "loadavg_1m_after": os.getloadavg()[0],
        },
        "settings": {"duration_s": duration, "repeats": repeats, "threads": 1},
        "max_action_diff_torch_vs_onnx": max_diff,
        "scenarios": scenarios,
        "ratios": ratios,
        "throughput_onnx_over_torch_geomean": geo,
        "forward_us": micro,
        "wall_s": time.monotonic() - t_start,
    }


def main(art: dict[str, Path], ours, duration: float, repeats: int, out: Path = RESULTS) -> int:
    result = run(art, ours, duration, repeats)
    write_json_atomic(out, result)
    print(backends_table(result))
    print(
        f"\nthroughput onnx / torch, geometric mean over the {len(result['ratios'])} scenarios: "
        f"{result['throughput_onnx_over_torch_geomean']:.2f}; wrote {out} in {result['wall_s']:.0f} s"
    )
    return 0
