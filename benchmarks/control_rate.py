"""A fixed-rate control loop acting over HTTP, over the WebSocket, and locally on the ONNX graph.

    .venv/bin/python benchmarks/control_rate.py [--bundle hopper-sac] [--seconds 10] [--rates 100 500]

One real ``seerl serve`` on 127.0.0.1 serves the bundle (its default strategy and members). For
each rate and transport, Hopper-v5 (the bundle's env, rebuilt from its manifest) is stepped by a
loop that starts tick k at t0 + k/rate: it takes the observation, gets the ensemble's action
(timed: the action latency), and steps the env. A tick misses its deadline when its action comes
later than t0 + (k+1)/rate. Transports: ``SeerlClient.act`` (HTTP, msgpack), ``client.session()``
(WebSocket, msgpack), and ``SeerlClient(url, local=True)`` (the graph of ``GET /model.onnx`` in
ONNX Runtime in this process, its /info check in a background thread every second). The loop
sleeps between ticks (no busy wait); after an env reset the schedule starts again. Writes
``results/control_rate.json``.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from loadgen import Server  # noqa: E402
from make_readme import control_rate_table  # noqa: E402

from clients.client import SeerlClient  # noqa: E402
from clients.envs import make_checked_env  # noqa: E402
from seerl.atomic import write_json_atomic  # noqa: E402
from server.runtime import resolve_backend, resolve_bundle_path  # noqa: E402

RESULTS = HERE / "results" / "control_rate.json"
TRANSPORTS = ("http", "websocket", "local_onnx")


def control_loop(act, env, rate: float, seconds: float, seed: int) -> dict:
    """Run ``act(obs) -> action`` at ``rate`` Hz for ``seconds``: latencies and deadlines."""
    period = 1.0 / rate
    ticks = round(rate * seconds)
    latencies = np.empty(ticks)
    missed = resets = 0
    obs, _ = env.reset(seed=seed)
    t0, k0 = time.perf_counter(), 0
    for k in range(ticks):
        start_at = t0 + (k - k0) * period
        delay = start_at - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        began = time.perf_counter()
        action = act(obs)
        done = time.perf_counter()
        latencies[k] = done - began
        missed += done > start_at + period
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            obs, _ = env.reset()
            resets += 1
            t0, k0 = time.perf_counter(), k + 1  # a new episode starts a new schedule
    ms = latencies * 1e3
    return {
        "rate_hz": rate,
        "ticks": ticks,
        "p50_ms": float(np.percentile(ms, 50)),
        "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(ms.max()),
        "missed": int(missed),
        "missed_share": missed / ticks,
        "episodes_reset": resets,
    }


def run(bundle: str, seconds: float, rates: list[float]) -> dict:
    torch.set_num_threads(1)
    path = resolve_bundle_path(bundle)
    server = Server("seerl", [sys.executable, "-m", "seerl.cli", "serve", str(path)])
    results: dict[str, dict] = {}
    try:
        server.wait_ready()
        url = f"http://127.0.0.1:{server.port}"
        with (
            SeerlClient(url, codec="msgpack") as client,
            SeerlClient(url, codec="msgpack", local=True, refresh_s=1.0) as local,
        ):
            info = client.info()
            env = make_checked_env(info)
            local.act(np.zeros(info["observation_space"]["shape"], dtype=np.float32))  # fetch
            with client.session() as session:
                acts = {
                    "http": lambda o: client.act(o).action,
                    "websocket": lambda o: session.act(o).action,
                    "local_onnx": lambda o: local.act(o).action,
                }
                for rate in rates:
                    for name in TRANSPORTS:
                        acts[name](env.observation_space.sample())  # warm
                        result = control_loop(acts[name], env, rate, seconds, seed=int(rate))
                        results[f"{name}_{rate:g}hz"] = {"transport": name, **result}
                        print(
                            f"{name:>10} at {rate:g} Hz: p50 {result['p50_ms']:.3f} ms, "
                            f"p99 {result['p99_ms']:.3f} ms, max {result['max_ms']:.2f} ms, "
                            f"missed {result['missed']}/{result['ticks']}",
                            flush=True,
                        )
            env.close()
    finally:
        server.stop()
    return {
        "bundle": info["bundle"],
        "env": info["env"]["id"],
        "server_backend": resolve_backend("auto"),  # what `seerl serve` picked (the default)
        "runs": results,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--bundle", default="hopper-sac", help="bundle dir or embedded name")
    parser.add_argument(
        "--seconds", type=float, default=10.0, help="seconds per rate and transport"
    )
    parser.add_argument("--rates", type=float, nargs="+", default=[100.0, 500.0], help="Hz")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    load_before = os.getloadavg()
    start = time.monotonic()
    result = run(args.bundle, args.seconds, args.rates)
    result.update(
        machine={
            "python": platform.python_version(),
            "torch": torch.__version__,
            "cpus": os.cpu_count(),
            "loadavg_1m_before": load_before[0],
            "loadavg_1m_after": os.getloadavg()[0],
        },
        settings={"seconds": args.seconds, "rates_hz": args.rates},
        wall_s=time.monotonic() - start,
    )
    write_json_atomic(args.out, result)
    print(control_rate_table(result))
    print(f"\nwrote {args.out} in {result['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
