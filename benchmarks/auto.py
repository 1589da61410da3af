"""What strategy auto costs a request, and how it learns with a fleet of clients (docs/auto.md).

Two parts, each against real ``seerl serve`` subprocesses on 127.0.0.1:

- **cost** (always): one server with ``--default auto`` serving ``cartpole-a2c``. Side by side,
  interleaved, medians of ``--repeats``: ``POST /act`` inside an open auto episode
  (``{"observation", "episode"}``) against the same candidate named explicitly
  (``{"observation", "strategy", "members"}``), at 1 and 16 connections. The ratio is what being
  in auto costs per request once the episode is open (opening it writes one row to the log,
  once per episode).
- **fleet** (``--fleet BUNDLE ...``): per bundle a fresh server with ``--default auto``, then
  ``--episodes`` episodes played by ``--clients`` clients side by side
  (``clients.feedback.play_reported``), each reported at its end. Per bundle: every episode's
  candidate and return in order, the decision's winner, and the bandit's state after.

    python benchmarks/auto.py [--duration 2.0] [--repeats 3]
    python benchmarks/auto.py --fleet runs/e10/*/bundle --episodes 1000 --clients 8

Writes ``benchmarks/results/auto.json`` (``--out``) and prints a table. Not a test: no thresholds.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from seerl.atomic import write_json_atomic  # noqa: E402
from seerl.embedded import embedded_bundle  # noqa: E402

sys.path.insert(0, str(REPO / "benchmarks"))
from loadgen import Server, http_request, measured_load, one_request  # noqa: E402

RESULTS = REPO / "benchmarks" / "results" / "auto.json"
TOKEN = "benchmark-feedback-token"
OBS = [0.01, -0.02, 0.03, 0.04]


def _server(name: str, bundle: Path, state: Path) -> Server:
    cmd = [sys.executable, "-m", "seerl.cli", "serve", str(bundle), "--backend", "torch",
           "--default", "auto", "--feedback-token", TOKEN, "--auto-state", str(state),
           "--no-access-log", "--log-level", "warning"]  # fmt: skip
    server = Server(name, cmd)
    server.wait_ready()
    return server


def _post(body: dict) -> bytes:
    return http_request("POST", "/act", json.dumps(body).encode())


def cost(duration: float, repeats: int) -> dict[str, Any]:
    """auto inside an open episode vs the same candidate named, 1 and 16 connections."""
    import asyncio

    bundle = embedded_bundle("cartpole-a2c")
    winner = json.loads((bundle / "manifest.json").read_text())["decision"]["winner"]
    named = {"observation": OBS, "strategy": winner["strategy"], "members": winner["members"]}
    with tempfile.TemporaryDirectory() as state:
        server = _server("auto", bundle, Path(state))
        try:
            status, body = asyncio.run(
                one_request(server.port, _post({"observation": OBS, "episode": "bench"}))
            )
            assert status == 200 and json.loads(body)["candidate"] == winner["name"], body
            cases = {"auto episode": _post({"observation": OBS, "episode": "bench"}),
                     "named candidate": _post(named)}  # fmt: skip
            runs: dict[str, dict[int, list[dict]]] = {k: {1: [], 16: []} for k in cases}
            for r in range(repeats):
                for connections in (1, 16):
                    for label, request in cases.items():
                        runs[label][connections].append(
                            measured_load(server, request, connections, duration)
                        )
                print(f"repeat {r + 1}/{repeats}", flush=True)
        finally:
            server.stop()
    table = {}
    for label, by_conn in runs.items():
        table[label] = {
            str(c): {
                "throughput_rps": statistics.median(x["throughput_rps"] for x in results),
                "p50_ms": statistics.median(x["p50_ms"] for x in results),
                "p99_ms": statistics.median(x["p99_ms"] for x in results),
            }
            for c, results in by_conn.items()
        }
    auto, plain = table["auto episode"], table["named candidate"]
    ratios = {
        c: {
            "p50": auto[c]["p50_ms"] / plain[c]["p50_ms"],
            "throughput": auto[c]["throughput_rps"] / plain[c]["throughput_rps"],
        }
        for c in ("1", "16")
    }
    return {"bundle": str(bundle.name), "cases": table, "auto_over_named": ratios,
            "duration_s": duration, "repeats": repeats, "runs": runs}  # fmt: skip


def fleet(bundles: list[Path], episodes: int, clients: int, seed: int) -> list[dict[str, Any]]:
    """Per bundle: ``episodes`` reported episodes from ``clients`` clients, in order."""
    from clients.client import SeerlClient
    from clients.feedback import play_reported

    out = []
    for bundle in bundles:
        with tempfile.TemporaryDirectory() as state:
            server = _server(bundle.name, bundle, Path(state))
            try:
                url = f"http://127.0.0.1:{server.port}"
                with SeerlClient(url, feedback_token=TOKEN, timeout=60) as client:
                    decision = client.info()["decision"]
                    start = time.monotonic()
                    document = play_reported(client, episodes=episodes, seed=seed,
                                             n_envs=clients)  # fmt: skip
            finally:
                server.stop()
        out.append(
            {
                "bundle": str(bundle),
                "winner": decision["winner"]["name"],
                "episodes": [(r["candidate"], r["return"]) for r in document["episodes"]],
                "candidates": document["candidates"],
                "after": document["after"],
                "seconds": time.monotonic() - start,
            }
        )
        print(f"{bundle}: {document['candidates']}", flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=2.0, help="seconds per measurement")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repeats (medians)")
    parser.add_argument("--fleet", type=Path, nargs="*", default=[], help="bundles for the fleet")
    parser.add_argument("--episodes", type=int, default=1000, help="fleet episodes per bundle")
    parser.add_argument("--clients", type=int, default=8, help="fleet clients side by side")
    parser.add_argument("--seed", type=int, default=700_000, help="fleet episode i: env seed +i")
    parser.add_argument("--out", type=Path, default=RESULTS, help=f"JSON ({RESULTS.name})")
    args = parser.parse_args(argv)
    started = time.monotonic()
    result: dict[str, Any] = {"cost": cost(args.duration, args.repeats)}
    if args.fleet:
        result["fleet"] = fleet(args.fleet, args.episodes, args.clients, args.seed)
    result["machine"] = {"python": platform.python_version(), "cpus": platform.machine()}
    result["wall_s"] = time.monotonic() - started
    write_json_atomic(args.out, result)
    print("| case | 1 conn req/s | p50 ms | 16 conns req/s | p50 ms |\n|---|---:|---:|---:|---:|")
    for label, row in result["cost"]["cases"].items():
        print(f"| {label} | {row['1']['throughput_rps']:,.0f} | {row['1']['p50_ms']:.3f} | "
              f"{row['16']['throughput_rps']:,.0f} | {row['16']['p50_ms']:.3f} |")  # fmt: skip
    ratio = result["cost"]["auto_over_named"]
    print(f"auto / named: p50 {ratio['1']['p50']:.2f}x at 1 connection, "
          f"{ratio['16']['p50']:.2f}x at 16; throughput {ratio['1']['throughput']:.2f}x, "
          f"{ratio['16']['throughput']:.2f}x")  # fmt: skip
    print(f"wrote {args.out} in {result['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
