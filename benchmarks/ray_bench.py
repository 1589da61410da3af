"""Ray Serve benchmark: ``seerl serve --ray --replicas 2`` against uvicorn on one machine.

Same members, requests and load client as ``serve_bench.py`` (5 SAC 256x256 actors on
Pendulum-v1, one JSON observation per POST /act, keep-alive connections), servers side by side,
scenarios interleaved over repeats and reported as medians:

- ``seerl serve`` (one uvicorn process) and ``seerl serve --workers 2`` (two uvicorn workers);
- ``seerl serve --ray --replicas 2`` (the same app in two Ray Serve replicas, behind Serve's proxy;
  the project's micro-batching inside each replica);
- a stripped-down deployment that batches with Ray Serve's own ``@serve.batch`` instead (same
  forward and ``average`` strategy, 2 replicas, in the same Ray cluster as the row above, at
  ``/batched/act``): does Serve's batching beat the project's? It validates less than the real
  app, so the comparison favours it.

On a 2-core machine the load client, Serve's proxy and the replicas share the cores: Ray's extra
hop (proxy -> replica over Ray RPC) costs latency there and its benefit (more machines) is absent.
Writes ``benchmarks/results/ray.json`` and prints a markdown table.

    python benchmarks/ray_bench.py [--duration 2.5] [--repeats 3]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import signal
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from fastapi import FastAPI, Request  # module level: the route's annotation must resolve here

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from loadgen import measured_load  # noqa: E402
from serve_bench import (  # noqa: E402
    PENDULUM_OBS,
    Server,
    build_artifacts,
    http_request,
    one_request,
    ours,
)

RESULTS = REPO / "benchmarks" / "results" / "ray.json"
CONNECTIONS = (1, 16)


# --------------------------------------------------------------------------- @serve.batch variant


def batched_application(bundle: str, max_batch: int, wait_s: float):
    """2 replicas answering POST /act with one ``@serve.batch``-ed fused forward."""
    from ray import serve

    api = FastAPI()

    @serve.deployment(num_replicas=2, ray_actor_options={"num_cpus": 1}, max_ongoing_requests=64)
    @serve.ingress(api)
    class ServeBatched:
        def __init__(self, bundle: str) -> None:
            import torch

            from server.runtime import load

            torch.set_num_threads(1)
            self.loaded = load(bundle)
            # "average" over every loaded member, resolved once for all requests
            self.average = self.loaded.resolve("average", self.loaded.member_indices)

        @serve.batch(max_batch_size=max_batch, batch_wait_timeout_s=wait_s)
        async def forward(self, observations: list[np.ndarray]) -> list[dict]:
            loaded = self.loaded
            out = loaded.forward(np.stack(observations))  # (N, 3) -> every member's outputs
            result = loaded.combine(out, self.average)
            return [
                {
                    "action": result.actions[i].tolist(),
                    "agreement": float(result.agreement[i]),
                    "strategy": "average",
                    "bundle": loaded.id,
                }
                for i in range(len(observations))
            ]

        @api.post("/act")
        async def act(self, request: Request) -> dict:
            from seerl.spaces import check_observations

            # Naming Request in the body makes cloudpickle ship it: FastAPI resolves the string
            # annotation (future annotations) in the replica against the pickled globals.
            assert isinstance(request, Request)
            body = await request.json()
            obs = check_observations(
                body["observation"], self.loaded.observation_space, batched=False
            )
            return await self.forward(obs[0])

    return ServeBatched.bind(bundle)


def run_ray_server(port: int, bundle: Path, max_batch: int, wait_s: float) -> None:
    """A local Ray with the real app at / and the @serve.batch variant at /batched."""
    import ray
    from ray import serve

    from server.ray_serve import APP_NAME, RayOptions, application

    os.environ["SEERL_BUNDLE"] = str(bundle)
    manifest = json.loads((bundle / "manifest.json").read_text())
    environment = {k: v for k, v in os.environ.items() if k.startswith("SEERL_")}
    # 4 logical CPUs for 2 + 2 replicas of one CPU each; they share the machine's cores
    ray.init(num_cpus=4, include_dashboard=False, logging_level="WARNING")
    quiet = {"log_level": "WARNING", "enable_access_log": False}
    serve.start(http_options={"host": "127.0.0.1", "port": port}, logging_config=quiet)
    # the variant first: once / answers, both applications are up
    serve.run(
        batched_application(str(bundle), max_batch, wait_s),
        name="batched",
        route_prefix="/batched",
        logging_config=quiet,
    )
    serve.run(
        application(environment, manifest["bundle_id"], RayOptions(replicas=2)),
        name=APP_NAME,
        route_prefix="/",
        logging_config=quiet,
    )
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    while not stop.wait(1.0):
        pass
    serve.shutdown()
    ray.shutdown()


# --------------------------------------------------------------------------- the benchmark


def wait_ready(server: Server, timeout: float) -> None:
    """Like ``Server.wait_ready`` but every probe has a timeout (a proxy may hold a request)."""
    import httpx

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if server.proc.poll() is not None:
            raise RuntimeError(
                f"{server.name} exited: {server.proc.stderr.read().decode()[-2000:]}"
            )
        try:
            if httpx.get(f"http://127.0.0.1:{server.port}/readyz", timeout=2).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.5)
    raise RuntimeError(f"{server.name} not ready after {timeout} s")


def _actions(port: int, path: str) -> np.ndarray:
    body = json.dumps({"observation": PENDULUM_OBS}).encode()
    status, payload = asyncio.run(one_request(port, http_request("POST", path, body)))
    assert status == 200, payload
    return np.asarray(json.loads(payload)["action"])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration", type=float, default=2.5, help="seconds measured per run")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repeats per scenario")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--serve-batch-size", type=int, default=32, help="@serve.batch max size")
    parser.add_argument(
        "--serve-batch-wait-ms", type=float, default=1.0, help="@serve.batch wait (ms)"
    )
    parser.add_argument("--ray-server", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--bundle", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--port", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.ray_server:
        run_ray_server(
            args.port, args.bundle, args.serve_batch_size, args.serve_batch_wait_ms / 1e3
        )
        return 0

    import ray
    import torch

    t_start = time.monotonic()
    load_before = os.getloadavg()
    root = Path(tempfile.mkdtemp(prefix="seerl-ray-bench-"))
    print(f"building SB3 SAC members and bundles in {root} ...", flush=True)
    bundle = build_artifacts(root)["sac5"]
    ray_cmd = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--ray-server",
        "--bundle",
        str(bundle),
        "--serve-batch-size",
        str(args.serve_batch_size),
        "--serve-batch-wait-ms",
        str(args.serve_batch_wait_ms),
    ]
    servers = {
        "uvicorn1": Server("uvicorn1", ours(bundle)),
        "uvicorn2": Server("uvicorn2", ours(bundle, "--workers", "2")),
        "ray": Server("ray", ray_cmd),
    }
    # name: (server, path); the Ray cluster serves both Ray rows
    targets = {
        "uvicorn_1_process": ("uvicorn1", "/act"),
        "uvicorn_2_workers": ("uvicorn2", "/act"),
        "ray_serve_2_replicas": ("ray", "/act"),
        "ray_serve_batch_2_replicas": ("ray", "/batched/act"),
    }
    body = json.dumps({"observation": PENDULUM_OBS}).encode()
    scenarios = {
        f"{name}_c{c}": (server, http_request("POST", path, body), c)
        for name, (server, path) in targets.items()
        for c in CONNECTIONS
    }
    runs: dict[str, list[dict]] = {name: [] for name in scenarios}
    try:
        for s in servers.values():
            wait_ready(s, timeout=240)
        reference = _actions(servers["uvicorn1"].port, "/act")
        max_diff = max(
            float(np.max(np.abs(_actions(servers[srv].port, path) - reference)))
            for srv, path in targets.values()
        )
        print(f"servers ready; max |action diff| across servers = {max_diff:.2e}", flush=True)
        for r in range(args.repeats):
            for name, (server, request, conns) in scenarios.items():
                runs[name].append(measured_load(servers[server], request, conns, args.duration))
            print(f"repeat {r + 1}/{args.repeats} ({time.monotonic() - t_start:.0f} s)", flush=True)
    finally:
        for s in servers.values():
            s.stop()

    def med(name: str, key: str) -> float:
        return statistics.median(run[key] for run in runs[name])

    result = {
        "machine": {
            "python": platform.python_version(),
            "torch": torch.__version__,
            "ray": ray.__version__,
            "cpus": os.cpu_count(),
            "loadavg_1m_before": load_before[0],
            "loadavg_1m_after": os.getloadavg()[0],
        },
        "settings": {
            "duration_s": args.duration,
            "repeats": args.repeats,
            "serve_batch_size": args.serve_batch_size,
            "serve_batch_wait_ms": args.serve_batch_wait_ms,
        },
        "max_action_diff_across_servers": max_diff,
        "scenarios": {
            name: {
                "p50_ms": med(name, "p50_ms"),
                "p99_ms": med(name, "p99_ms"),
                "throughput_rps": med(name, "throughput_rps"),
                "runs": runs[name],
            }
            for name in runs
        },
        "wall_s": time.monotonic() - t_start,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(markdown(result))
    print(f"\nwrote {args.out} in {result['wall_s']:.0f} s")
    return 0


LABELS = {
    "uvicorn_1_process": "`seerl serve` (1 uvicorn process)",
    "uvicorn_2_workers": "`seerl serve --workers 2`",
    "ray_serve_2_replicas": "`seerl serve --ray --replicas 2`",
    "ray_serve_batch_2_replicas": "Ray `@serve.batch` variant, 2 replicas",
}


def markdown(result: dict) -> str:
    m, s = result["machine"], result["scenarios"]
    lines = [
        f"Machine: {m['cpus']} CPUs, torch {m['torch']}, ray {m['ray']}, 1-min load average "
        f"{m['loadavg_1m_before']:.1f} before / {m['loadavg_1m_after']:.1f} after; "
        f"{result['settings']['repeats']} interleaved repeats x "
        f"{result['settings']['duration_s']} s, medians. /act, 5 SAC members, JSON, 1 observation.",
        "",
        "| server | conns | req/s | p50 ms | p99 ms |",
        "|---|---:|---:|---:|---:|",
    ]
    for key, label in LABELS.items():
        for c in CONNECTIONS:
            r = s[f"{key}_c{c}"]
            lines.append(
                f"| {label} | {c} | {r['throughput_rps']:.0f} | {r['p50_ms']:.2f} | "
                f"{r['p99_ms']:.2f} |"
            )
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
