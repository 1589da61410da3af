"""A client stepping an env with the ensemble: over HTTP, over the WebSocket session, in-process.

    .venv/bin/python benchmarks/client_loop.py [--bundle seerl/bundles/hopper-sac] [--steps 2000]

One real ``seerl serve`` subprocess on 127.0.0.1 serves the bundle; the same env (rebuilt from the
manifest) is stepped for ``--steps`` steps per transport, the three transports interleaved over
``--repeats`` rounds, and the table gives env steps per second including the env's own step
(what a control loop sees) and the ensemble call alone. Results: ``results/client_loop.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import torch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from loadgen import Server  # noqa: E402

from clients.client import SeerlClient  # noqa: E402
from clients.envs import make_checked_env  # noqa: E402
from clients.local import LocalEnsemble  # noqa: E402
from seerl.atomic import write_text_atomic  # noqa: E402


def _loop(act, env, steps: int, seed: int) -> tuple[float, float]:
    """Step ``env`` for ``steps`` steps with ``act(obs) -> action``: (total s, s inside act)."""
    obs, _ = env.reset(seed=seed)
    in_act = 0.0
    start = time.perf_counter()
    for _ in range(steps):
        t = time.perf_counter()
        action = act(obs)
        in_act += time.perf_counter() - t
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            obs, _ = env.reset()
    return time.perf_counter() - start, in_act


def run(bundle: Path, steps: int, repeats: int, strategy: str | None) -> dict:
    torch.set_num_threads(1)  # as the server runs its forward (seerl serve --torch-threads 1)
    server = Server("seerl", [sys.executable, "-m", "seerl.cli", "serve", str(bundle)])
    try:
        server.wait_ready()
        url = f"http://127.0.0.1:{server.port}"
        local = LocalEnsemble(bundle)
        with SeerlClient(url, codec="msgpack") as client:
            info = client.info()
            env = make_checked_env(info)
            opts = {"strategy": strategy} if strategy else {}
            samples: dict[str, list[tuple[float, float]]] = {
                "http": [],
                "websocket": [],
                "local": [],
            }
            for r in range(repeats):
                samples["http"].append(_loop(lambda o: client.act(o, **opts).action, env, steps, r))
                with client.session() as session:
                    samples["websocket"].append(
                        _loop(lambda o, s=session: s.act(o, **opts).action, env, steps, r)
                    )
                samples["local"].append(_loop(lambda o: local.act(o, **opts).action, env, steps, r))
            env.close()
    finally:
        server.stop()
    rows = {}
    for name, runs in samples.items():
        total = statistics.median(steps / t for t, _ in runs)
        act = statistics.median(steps / a for _, a in runs)
        rows[name] = {"steps_per_s": total, "act_calls_per_s": act, "runs": runs}
    base = rows["local"]["steps_per_s"]
    for row in rows.values():
        row["vs_local"] = row["steps_per_s"] / base
    return {
        "bundle": str(bundle),
        "env": info["env"]["id"],
        "members": [m["index"] for m in info["members"]],
        "strategy": strategy or info["default_strategy"],
        "steps": steps,
        "repeats": repeats,
        "rows": rows,
        "machine": {
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "loadavg_1m": os.getloadavg()[0],
        },
    }


def table(result: dict) -> str:
    lines = [
        f"{result['env']}, members {result['members']}, strategy {result['strategy']}, "
        f"{result['steps']} steps x {result['repeats']} rounds",
        "",
        "| transport | env steps/s (with env.step) | ensemble calls/s | vs in-process |",
        "|---|---:|---:|---:|",
    ]
    labels = {"http": "HTTP (msgpack)", "websocket": "WebSocket session", "local": "in-process"}
    for name, row in result["rows"].items():
        lines.append(
            f"| {labels[name]} | {row['steps_per_s']:.0f} | {row['act_calls_per_s']:.0f} | "
            f"{row['vs_local']:.2f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default = HERE.parent / "seerl" / "bundles" / "hopper-sac"
    parser.add_argument("--bundle", type=Path, default=default, help=f"(default {default})")
    parser.add_argument("--steps", type=int, default=2000, help="env steps per round (2000)")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved rounds (3)")
    parser.add_argument("--strategy", default=None, help="(default: the bundle's)")
    parser.add_argument("--out", type=Path, default=HERE / "results" / "client_loop.json")
    args = parser.parse_args(argv)
    if not (args.bundle / "manifest.json").is_file():
        parser.error(f"{args.bundle}: not a bundle (no manifest.json)")
    result = run(args.bundle, args.steps, args.repeats, args.strategy)
    print(table(result))
    write_text_atomic(args.out, json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
