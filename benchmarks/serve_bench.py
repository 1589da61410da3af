"""Serving benchmark (Performance): real uvicorn servers on 127.0.0.1, a raw load client.

Measured side by side in one run, every scenario repeated (interleaved) and reported as medians:

- /act with 5 members vs 1 member (p50 ratio, 1 connection), /act vs GET /healthz (p50 ratio);
- ours vs a naive FastAPI server that loops SB3 ``model.predict`` over the same 5 SAC members and
  averages (throughput, p50, p99 at 16 connections);
- (4, 84, 84) uint8 observations: msgpack vs JSON (codec round trip and the whole /act);
- micro-batching on vs off at 32 connections;
- the stacked forward alone: loop over members vs ``torch.func.vmap`` vs ``baddbmm`` at batch 1.

The load client is hand-written over asyncio streams (keep-alive HTTP/1.1, pre-encoded requests):
an httpx client saturates before the server does. Members are SB3 SAC actors built on
Pendulum-v1 without training (random init, SB3's default 256x256 MLP), exported to a bundle, so
both servers compute the same actions (checked). Writes ``benchmarks/results/serve.json`` and
prints a markdown table. Not a test: no thresholds here.

    python benchmarks/serve_bench.py [--duration 2.5] [--repeats 3]
    python benchmarks/serve_bench.py --backends   # torch vs ONNX Runtime forward (serve_backends.py)
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from pydantic import BaseModel

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from seerl.arrays import array_to_map  # noqa: E402
from seerl.atomic import write_json_atomic  # noqa: E402
from seerl.bundle_write import write_bundle  # noqa: E402
from seerl.policies import MemberPolicy, PolicySpec  # noqa: E402
from seerl.spaces import BoxSpace, DiscreteSpace, space_to_json  # noqa: E402
from seerl.wire import MSGPACK  # noqa: E402

sys.path.insert(0, str(REPO / "benchmarks"))
from loadgen import Server, http_request, measured_load, one_request  # noqa: E402
from serve_micro import PENDULUM_OBS, codec_micro, stacked_forward_micro  # noqa: E402

RESULTS = REPO / "benchmarks" / "results" / "serve.json"
SAC_SPEC = {
    "features": {"type": "flatten"},
    "trunk": {"hidden": [256, 256], "activation": "relu"},
    "head": {"type": "squashed_gaussian", "log_std_min": -20.0, "log_std_max": 2.0},
}
CNN_SPEC = {
    "features": {"type": "nature_cnn", "features_dim": 512},
    "image_scale": 255.0,
    "trunk": {"hidden": [], "activation": "relu"},
    "head": {"type": "categorical"},
}


# --------------------------------------------------------------------------- bundles and models


def sac_actor_tensors(model) -> dict[str, torch.Tensor]:
    """SB3 SAC actor -> seerl squashed_gaussian tensors (latent_pi -> trunk, mu/log_std -> head)."""
    actor = model.actor
    linears = [m for m in actor.latent_pi if isinstance(m, torch.nn.Linear)]
    out = {}
    for i, layer in enumerate(linears):
        out[f"trunk.{i}.weight"], out[f"trunk.{i}.bias"] = layer.weight, layer.bias
    out["head.mean.weight"], out["head.mean.bias"] = actor.mu.weight, actor.mu.bias
    out["head.log_std.weight"], out["head.log_std.bias"] = actor.log_std.weight, actor.log_std.bias
    return {k: v.detach().clone() for k, v in out.items()}


def _manifest(env_id: str, obs_space, action_space, spec: dict, n: int, default: str) -> dict:
    return {
        "env": {"id": env_id, "kwargs": {}, "wrappers": []},
        "observation_space": space_to_json(obs_space),
        "action_space": space_to_json(action_space),
        "algorithm": {
            "name": "sac" if "squashed" in json.dumps(spec) else "ppo",
            "hyperparameters": {},
        },
        "policy": spec,
        "members": [
            {
                "index": k,
                "cycle": k + 1,
                "step": 1000 * (k + 1),
                "train_return": 0.0,
                "weight": 1.0 / n,
                "selected": True,
            }
            for k in range(n)
        ],
        "selection": {"selector": "all", "chosen": list(range(n))},
        "default_strategy": default,
    }


def build_artifacts(root: Path) -> dict[str, Path]:
    """5 SB3 SAC models on Pendulum-v1 (zips for the naive server), the same actors as 5- and
    1-member bundles, and a 1-member Nature-CNN bundle for (4, 84, 84) uint8 observations."""
    import gymnasium as gym
    from stable_baselines3 import SAC

    env = gym.make("Pendulum-v1")
    models_dir = root / "sb3"
    models_dir.mkdir(parents=True)
    tensors = {}
    for k in range(5):
        model = SAC("MlpPolicy", env, seed=k, buffer_size=1000, device="cpu")
        model.save(models_dir / f"member-{k}.zip")
        tensors[k] = sac_actor_tensors(model)
    obs_space, action_space = env.observation_space, env.action_space
    out = {"sb3": models_dir}
    for name, n in (("sac5", 5), ("sac1", 1)):
        manifest = _manifest("Pendulum-v1", obs_space, action_space, SAC_SPEC, n, "average")
        out[name] = write_bundle(root / name, manifest, {k: tensors[k] for k in range(n)})
    image = BoxSpace((4, 84, 84), "uint8", np.zeros((4, 84, 84)), np.full((4, 84, 84), 255.0))
    torch.manual_seed(0)
    cnn = MemberPolicy(PolicySpec.from_json(CNN_SPEC), image, DiscreteSpace(6)).state_dict()
    manifest = _manifest("ALE/Pong-v5", image, DiscreteSpace(6), CNN_SPEC, 1, "majority_vote")
    out["cnn"] = write_bundle(root / "cnn", manifest, {0: cnn})
    return out


# --------------------------------------------------------------------------- the naive server


class NaiveActRequest(BaseModel):
    observation: list[float]
    return_members: bool = False


def naive_app(models_dir: Path):
    """What a user writes by hand: load 5 SB3 models, loop ``model.predict``, average."""
    from fastapi import FastAPI
    from stable_baselines3 import SAC

    models = [SAC.load(p, device="cpu") for p in sorted(models_dir.glob("member-*.zip"))]
    app = FastAPI()

    @app.post("/act")
    def act(request: NaiveActRequest) -> dict:
        obs = np.asarray(request.observation, dtype=np.float32)
        actions = [model.predict(obs, deterministic=True)[0] for model in models]
        return {
            "action": np.mean(actions, axis=0).tolist(),
            "member_actions": np.asarray(actions).tolist(),
        }

    @app.get("/healthz")
    def healthz() -> dict:
        return {"status": "ok"}

    return app


def run_naive_server(port: int, models_dir: Path) -> None:
    import uvicorn

    uvicorn.run(
        naive_app(models_dir), host="127.0.0.1", port=port, log_level="warning", access_log=False
    )


# --------------------------------------------------------------------------- servers


def ours(bundle: Path, *flags: str) -> list[str]:
    return [sys.executable, "-m", "seerl.cli", "serve", str(bundle), "--no-access-log",
            "--log-level", "warning", *flags]  # fmt: skip


# --------------------------------------------------------------------------- the run


def check_same_actions(port_ours: int, port_naive: int) -> float:
    """Max |difference| of the 5 member actions between our server and SB3's predict."""
    body = json.dumps({"observation": PENDULUM_OBS, "return_members": True}).encode()
    _, a = asyncio.run(one_request(port_ours, http_request("POST", "/act", body)))
    _, b = asyncio.run(one_request(port_naive, http_request("POST", "/act", body)))
    ours_members = np.asarray(json.loads(a)["member_actions"])
    naive_members = np.asarray(json.loads(b)["member_actions"])
    return float(np.max(np.abs(ours_members - naive_members)))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration", type=float, default=2.5, help="seconds measured per run")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repeats per scenario")
    parser.add_argument(
        "--out", type=Path, default=None, help="results file (default results/serve.json, or "
        "results/serve_backends.json with --backends)"
    )  # fmt: skip
    parser.add_argument(
        "--backends",
        action="store_true",
        help="compare seerl serve --backend torch and onnx instead (results/serve_backends.json)",
    )
    parser.add_argument("--naive-server", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--models", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--port", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.naive_server:
        run_naive_server(args.port, args.models)
        return 0

    t_start = time.monotonic()
    load_before = os.getloadavg()
    root = Path(tempfile.mkdtemp(prefix="seerl-bench-"))
    print(f"building SB3 SAC members and bundles in {root} ...", flush=True)
    art = build_artifacts(root)
    if args.backends:
        import serve_backends

        out = args.out or serve_backends.RESULTS
        return serve_backends.main(art, ours, args.duration, args.repeats, out)
    args.out = args.out or RESULTS
    naive_cmd = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--naive-server",
        "--models",
        str(art["sb3"]),
    ]
    servers = {
        "ours5": Server("ours5", ours(art["sac5"])),
        "ours5_nobatch": Server("ours5_nobatch", ours(art["sac5"], "--batching", "off")),
        "ours1": Server("ours1", ours(art["sac1"])),
        "naive": Server("naive", naive_cmd),
        "cnn": Server("cnn", ours(art["cnn"])),
    }
    try:
        for s in servers.values():
            s.wait_ready()
        max_diff = check_same_actions(servers["ours5"].port, servers["naive"].port)
        print(f"servers ready; ours vs SB3 predict, max |member action diff| = {max_diff:.2e}")

        import msgpack

        image = np.random.default_rng(1).integers(0, 256, size=(4, 84, 84), dtype=np.uint8)
        act = http_request("POST", "/act", json.dumps({"observation": PENDULUM_OBS}).encode())
        scenarios = {
            # name: (server, request, connections)
            "healthz_c1": ("ours5", http_request("GET", "/healthz"), 1),
            "act5_c1": ("ours5", act, 1),
            "act1_c1": ("ours1", act, 1),
            "ours_c16": ("ours5", act, 16),
            "naive_c16": ("naive", act, 16),
            "naive_c1": ("naive", act, 1),
            "cnn_json_c1": (
                "cnn",
                http_request("POST", "/act", json.dumps({"observation": image.tolist()}).encode()),
                1,
            ),
            "cnn_msgpack_c1": (
                "cnn",
                http_request(
                    "POST", "/act", msgpack.packb({"observation": array_to_map(image)}), MSGPACK
                ),
                1,
            ),
            "batching_on_c32": ("ours5", act, 32),
            "batching_off_c32": ("ours5_nobatch", act, 32),
        }
        runs: dict[str, list[dict]] = {name: [] for name in scenarios}
        for r in range(args.repeats):
            for name, (server, request, conns) in scenarios.items():
                # with the server's own CPU per request: latency at 1 conn is mostly this, here
                runs[name].append(measured_load(servers[server], request, conns, args.duration))
            print(
                f"repeat {r + 1}/{args.repeats} done ({time.monotonic() - t_start:.0f} s)",
                flush=True,
            )
    finally:
        for s in servers.values():
            s.stop()

    print("micro-benchmarks ...", flush=True)
    forward = stacked_forward_micro(art["sac5"])
    codec = codec_micro(art["cnn"])

    def med(name: str, key: str) -> float:
        return statistics.median(run[key] for run in runs[name])

    def spread(name: str, key: str) -> float:
        values = [run[key] for run in runs[name]]
        return (max(values) - min(values)) / statistics.median(values) if len(values) > 1 else 0.0

    summary = {
        "act5_vs_act1_p50_ratio": med("act5_c1", "p50_ms") / med("act1_c1", "p50_ms"),
        "act_vs_healthz_p50_ratio": med("act5_c1", "p50_ms") / med("healthz_c1", "p50_ms"),
        "act_vs_healthz_server_cpu_ratio": med("act5_c1", "server_cpu_us_per_request")
        / med("healthz_c1", "server_cpu_us_per_request"),
        "ours_vs_naive_throughput_c16": med("ours_c16", "throughput_rps")
        / med("naive_c16", "throughput_rps"),
        "cnn_msgpack_vs_json_act_p50_speedup": med("cnn_json_c1", "p50_ms")
        / med("cnn_msgpack_c1", "p50_ms"),
        "codec_msgpack_vs_json_speedup": codec["json_us"] / codec["msgpack_us"],
        "batching_on_vs_off_throughput_c32": med("batching_on_c32", "throughput_rps")
        / med("batching_off_c32", "throughput_rps"),
        "baddbmm_vs_loop_speedup": forward["loop_us"] / forward["baddbmm_us"],
    }
    noise = {name: spread(name, "p50_ms") for name in runs}
    result = {
        "machine": {
            "python": platform.python_version(),
            "torch": torch.__version__,
            "cpus": os.cpu_count(),
            "processor": platform.processor() or platform.machine(),
            # other work on the machine skews every number: the 1-min load average around the run
            "loadavg_1m_before": load_before[0],
            "loadavg_1m_after": os.getloadavg()[0],
        },
        "settings": {"duration_s": args.duration, "repeats": args.repeats},
        "member_action_max_diff_vs_sb3": max_diff,
        "scenarios": {
            name: {
                "p50_ms": med(name, "p50_ms"),
                "p99_ms": med(name, "p99_ms"),
                "throughput_rps": med(name, "throughput_rps"),
                "server_cpu_us_per_request": med(name, "server_cpu_us_per_request"),
                "p50_spread": noise[name],
                "runs": runs[name],
            }
            for name in runs
        },
        "stacked_forward_batch1_us": forward,
        "codec_4x84x84_uint8": codec,
        "summary": summary,
        "wall_s": time.monotonic() - t_start,
    }
    write_json_atomic(args.out, result)
    print(markdown(result))
    print(f"\nwrote {args.out} in {result['wall_s']:.0f} s")
    return 0


def markdown(result: dict) -> str:
    s, f, c = (
        result["scenarios"],
        result["stacked_forward_batch1_us"],
        result["codec_4x84x84_uint8"],
    )
    sm = result["summary"]
    rows = [
        ("GET /healthz, 1 conn", "healthz_c1"),
        ("/act 5 members, 1 conn", "act5_c1"),
        ("/act 1 member, 1 conn", "act1_c1"),
        ("naive SB3 loop (5), 1 conn", "naive_c1"),
        ("/act 5 members, 16 conns", "ours_c16"),
        ("naive SB3 loop (5), 16 conns", "naive_c16"),
        ("/act 5 members, 32 conns, batching on", "batching_on_c32"),
        ("/act 5 members, 32 conns, batching off", "batching_off_c32"),
        ("/act (4,84,84) uint8 JSON, 1 conn", "cnn_json_c1"),
        ("/act (4,84,84) uint8 msgpack, 1 conn", "cnn_msgpack_c1"),
    ]
    lines = [
        f"Machine: {result['machine']['cpus']} CPUs, torch {result['machine']['torch']}, "
        f"1-min load average {result['machine']['loadavg_1m_before']:.1f} before / "
        f"{result['machine']['loadavg_1m_after']:.1f} after; "
        f"{result['settings']['repeats']} interleaved repeats x {result['settings']['duration_s']} s, "
        "medians; spread = (max - min) / median of p50 over repeats.",
        "",
        "| scenario | req/s | p50 ms | p99 ms | p50 spread | server CPU µs/req |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for label, key in rows:
        r = s[key]
        lines.append(
            f"| {label} | {r['throughput_rps']:.0f} | {r['p50_ms']:.3f} | {r['p99_ms']:.3f} | "
            f"{r['p50_spread']:.0%} | {r['server_cpu_us_per_request']:.0f} |"
        )
    lines += [
        "",
        "| comparison | result | target |",
        "|---|---:|---|",
        f"| /act 5 vs 1 member, p50 ratio | {sm['act5_vs_act1_p50_ratio']:.2f} | <= 1.2 |",
        f"| /act vs /healthz, p50 ratio | {sm['act_vs_healthz_p50_ratio']:.2f} | <= 1.6 |",
        f"| /act vs /healthz, server CPU per request | {sm['act_vs_healthz_server_cpu_ratio']:.2f} | |",
        f"| ours / naive throughput, 16 conns | {sm['ours_vs_naive_throughput_c16']:.1f}x | >= 3x |",
        f"| msgpack vs JSON, codec round trip (4,84,84) | {sm['codec_msgpack_vs_json_speedup']:.0f}x "
        f"({c['msgpack_us']:.0f} vs {c['json_us']:.0f} µs; {c['msgpack_bytes']} vs {c['json_bytes']} B) | >= 5x |",
        f"| msgpack vs JSON, whole /act p50 (4,84,84) | {sm['cnn_msgpack_vs_json_act_p50_speedup']:.1f}x | |",
        f"| batching on / off throughput, 32 conns | {sm['batching_on_vs_off_throughput_c32']:.2f}x | |",
        "",
        "| stacked forward, batch 1, five 256x256 MLPs | µs |",
        "|---|---:|",
        f"| loop over members | {f['loop_us']:.0f} |",
        f"| torch.func.vmap | {f['vmap_us']:.0f} |",
        f"| baddbmm on stacked weights (ours) | {f['baddbmm_us']:.0f} |",
        f"| one member | {f['one_member_us']:.0f} |",
        f"| baddbmm, right after reading 16 MB (cold caches) | {f['baddbmm_cold_cache_us']:.0f} |",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
