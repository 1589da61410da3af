"""Serving a CNN ensemble: a real Pong bundle, (4, 84, 84) uint8 frames over msgpack.

    .venv/bin/python benchmarks/serve_cnn.py [--run RUN_DIR] [--duration 2.5] [--repeats 3]

Without ``--run`` it trains one first: ``seerl train PongNoFrameskip-v4 --algo a2c`` for 8,000
env steps (RL Zoo's atari preset, M = 5 snapshots of Nature-CNN policies; about 2 min of one
core), so the members are the trainer's own exports, not random networks. ``seerl select
--selector last-m`` writes bundles of the last 1, 3 and 5 snapshots; each is served by two real
``seerl serve`` processes on 127.0.0.1, micro-batching on and off (a server runs one forward of
the members a request combines: the bundle's selected ones, or those it names). Requests are
msgpack bodies holding one stacked observation from the env itself, ``majority_vote``; one more
scenario names the 5-member bundle's last snapshot alone (``members``), against the 1-member
bundle. Every scenario (members
x connections x batching) is repeated, interleaved, and reported as medians. Then a control loop
steps the env with the 3-member ensemble over HTTP, over the WebSocket session and in-process
(``client_loop.py``). Writes ``results/serve_cnn.json``; not a test, no thresholds.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(HERE))

import client_loop  # noqa: E402
import msgpack  # noqa: E402
from cnn_tables import cnn_tables  # noqa: E402
from loadgen import Server, http_request, measured_load, one_request  # noqa: E402

from seerl.arrays import array_to_map  # noqa: E402
from seerl.atomic import write_json_atomic  # noqa: E402
from seerl.envspec import make_env  # noqa: E402
from seerl.wire import MSGPACK  # noqa: E402

RESULTS = HERE / "results" / "serve_cnn.json"
TRAIN_STEPS = 8000
MEMBER_COUNTS = (1, 3, 5)
CONNECTIONS = (1, 16)


QUIET = {**os.environ, "OMP_NUM_THREADS": "1"}


def train_run(root: Path) -> Path:
    """A Pong run of 5 snapshots from the trainer (no measuring or decision: speed only)."""
    run = root / "pong"
    cmd = [
        sys.executable, "-m", "seerl.cli", "train", "PongNoFrameskip-v4", "--algo", "a2c",
        "--timesteps", str(TRAIN_STEPS), "--selector", "last-m", "--eval-episodes", "0",
        "--decide-episodes", "0", "--out", str(run),
    ]  # fmt: skip
    subprocess.run(cmd, check=True, env=QUIET)
    return run


def last_m_bundle(run: Path, m: int, out: Path) -> Path:
    """The run's last ``m`` snapshots as a bundle (``seerl select``, no decision)."""
    cmd = [
        sys.executable, "-m", "seerl.cli", "select", str(run), "--members", str(m),
        "--selector", "last-m", "--decide-episodes", "0", "--quiet", "--out", str(out),
    ]  # fmt: skip
    subprocess.run(cmd, check=True, env=QUIET, stdout=subprocess.DEVNULL)
    return out


def stacked_frame(manifest: dict) -> object:
    """One observation as the bundle's env gives it (reset, then 20 no-op steps)."""
    env = make_env(manifest["env"])
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        obs, *_ = env.step(0)
    env.close()
    return obs


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, default=None, help="a Pong run of 5 snapshots")
    parser.add_argument("--duration", type=float, default=2.5, help="seconds measured per run")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repeats per scenario")
    parser.add_argument("--loop-steps", type=int, default=500, help="env steps per loop round")
    parser.add_argument("--out", type=Path, default=RESULTS, help=f"(default {RESULTS})")
    args = parser.parse_args(argv)
    t_start = time.monotonic()
    load_before = os.getloadavg()
    root = Path(tempfile.mkdtemp(prefix="seerl-cnn-bench-"))
    run = args.run or train_run(root)
    bundles = {m: last_m_bundle(run, m, root / f"last-{m}") for m in MEMBER_COUNTS}
    manifest = json.loads((bundles[5] / "manifest.json").read_text())
    obs = stacked_frame(manifest)
    print(f"run {run}: observation {obs.shape} {obs.dtype}", flush=True)

    def serve(m: int, *flags: str) -> list[str]:
        return [sys.executable, "-m", "seerl.cli", "serve", str(bundles[m]), "--no-access-log",
                "--log-level", "warning", *flags]  # fmt: skip

    servers = {
        (m, b): Server(f"m{m}-batching-{b}", serve(m, "--batching", b))
        for m in MEMBER_COUNTS
        for b in ("on", "off")
    }
    body = {"observation": array_to_map(obs), "strategy": "majority_vote"}
    act = http_request("POST", "/act", msgpack.packb(body), MSGPACK)
    # one member of the 5-member bundle, named by the request: its stack alone runs
    last = max(int(r["index"]) for r in manifest["members"] if r.get("selected"))
    one = http_request("POST", "/act", msgpack.packb({**body, "members": [last]}), MSGPACK)
    scenarios = {
        f"m{m}_c{c}_{b}": ((m, b), c, act)
        for m in MEMBER_COUNTS
        for c in CONNECTIONS
        for b in ("on", "off")
    }
    scenarios |= {f"m5_one_member_c{c}_on": ((5, "on"), c, one) for c in CONNECTIONS}
    runs: dict[str, list[dict]] = {name: [] for name in scenarios}
    try:
        for s in servers.values():
            s.wait_ready()
        for (m, _), s in servers.items():
            status, answer = asyncio.run(one_request(s.port, act))
            members = msgpack.unpackb(answer).get("members") if status == 200 else None
            if members is None or len(members) != m:
                raise RuntimeError(f"{s.name}: /act answered {status}: {answer[:300]!r}")
        for r in range(args.repeats):
            for name, (server, conns, request) in scenarios.items():
                runs[name].append(measured_load(servers[server], request, conns, args.duration))
            print(f"repeat {r + 1}/{args.repeats} ({time.monotonic() - t_start:.0f} s)", flush=True)
    finally:
        for s in servers.values():
            s.stop()

    def med(name: str, key: str) -> float:
        return statistics.median(run[key] for run in runs[name])

    scenario_rows = {
        name: {
            "members": server[0],
            "answering": 1 if request is one else server[0],  # members the answer combines
            "connections": conns,
            "batching": server[1],
            "throughput_rps": med(name, "throughput_rps"),
            "p50_ms": med(name, "p50_ms"),
            "p99_ms": med(name, "p99_ms"),
            "server_cpu_us_per_request": med(name, "server_cpu_us_per_request"),
            "runs": runs[name],
        }
        for name, (server, conns, request) in scenarios.items()
    }
    summary = {
        "p50_5_vs_1_member_c1": scenario_rows["m5_c1_on"]["p50_ms"]
        / scenario_rows["m1_c1_on"]["p50_ms"],
        "p50_3_vs_1_member_c1": scenario_rows["m3_c1_on"]["p50_ms"]
        / scenario_rows["m1_c1_on"]["p50_ms"],
        # a one-member answer of the 5-member bundle against the one-member bundle (goal <= 1.2)
        "p50_one_of_5_vs_1_member_bundle_c1": scenario_rows["m5_one_member_c1_on"]["p50_ms"]
        / scenario_rows["m1_c1_on"]["p50_ms"],
        **{
            f"batching_on_vs_off_throughput_m{n}_c16": scenario_rows[f"m{n}_c16_on"][
                "throughput_rps"
            ]
            / scenario_rows[f"m{n}_c16_off"]["throughput_rps"]
            for n in MEMBER_COUNTS
        },
    }
    print("control loop (HTTP, WebSocket, in-process) ...", flush=True)
    loop = client_loop.run(bundles[3], args.loop_steps, args.repeats, None)
    result = {
        "run": str(run),
        "env": manifest["env"]["id"],
        "observation": {"shape": list(obs.shape), "dtype": str(obs.dtype)},
        "policy": manifest.get("policy"),
        "settings": {"duration_s": args.duration, "repeats": args.repeats},
        "machine": {
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "loadavg_1m_before": load_before[0],
            "loadavg_1m_after": os.getloadavg()[0],
        },
        "scenarios": scenario_rows,
        "summary": summary,
        "client_loop": loop,
        "wall_s": time.monotonic() - t_start,
    }
    write_json_atomic(args.out, result)
    print("\n".join(cnn_tables(result)))
    print(f"\nwrote {args.out} in {result['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
