"""Serving benchmark (issue 5, Performance): real uvicorn servers on 127.0.0.1, a raw load client.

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
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from pydantic import BaseModel

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from seerl.bundle import load_bundle, write_bundle  # noqa: E402
from seerl.policies import MemberPolicy, PolicySpec  # noqa: E402
from seerl.spaces import BoxSpace, DiscreteSpace, space_to_json  # noqa: E402
from server.codecs import JSON, MSGPACK, decode, encode, pack_array  # noqa: E402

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
PENDULUM_OBS = [0.6, -0.8, 0.3]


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


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """A server subprocess on 127.0.0.1; ready once GET /healthz answers 200."""

    def __init__(self, name: str, cmd: list[str]) -> None:
        self.name, self.port = name, free_port()
        env = {k: v for k, v in os.environ.items() if not k.startswith("SEERL_")}
        env["PYTHONPATH"] = str(REPO)
        self.proc = subprocess.Popen(
            [*cmd, "--port", str(self.port)],
            cwd=REPO,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )

    def wait_ready(self, timeout: float = 90.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(
                    f"{self.name} exited: {self.proc.stderr.read().decode()[-2000:]}"
                )
            try:
                status, _ = asyncio.run(one_request(self.port, http_request("GET", "/healthz")))
                if status == 200:
                    return
            except OSError:
                pass
            time.sleep(0.2)
        raise RuntimeError(f"{self.name} not ready after {timeout} s")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()


def ours(bundle: Path, *flags: str) -> list[str]:
    return [sys.executable, "-m", "seerl.cli", "serve", str(bundle), "--no-access-log",
            "--log-level", "warning", *flags]  # fmt: skip


# --------------------------------------------------------------------------- the load client


def http_request(method: str, path: str, body: bytes = b"", content_type: str = JSON) -> bytes:
    head = f"{method} {path} HTTP/1.1\r\nHost: 127.0.0.1\r\n"
    if body:
        head += f"Content-Type: {content_type}\r\nContent-Length: {len(body)}\r\n"
    return head.encode() + b"\r\n" + body


async def _read_response(reader: asyncio.StreamReader) -> tuple[int, bytes]:
    head = await reader.readuntil(b"\r\n\r\n")
    lines = head.split(b"\r\n")
    status = int(lines[0].split(b" ", 2)[1])
    length = 0
    for line in lines[1:]:
        name, _, value = line.partition(b":")
        if name.strip().lower() == b"content-length":
            length = int(value)
    return status, await reader.readexactly(length)


async def one_request(port: int, request: bytes) -> tuple[int, bytes]:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    try:
        writer.write(request)
        return await _read_response(reader)
    finally:
        writer.close()


async def _load(
    port: int, request: bytes, connections: int, duration: float, warmup: float
) -> dict:
    loop = asyncio.get_running_loop()
    start = loop.time()
    record_from, stop_at = start + warmup, start + warmup + duration
    latencies: list[float] = []
    statuses: dict[int, int] = {}

    async def connection() -> None:
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        writer.get_extra_info("socket").setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        try:
            while True:
                t0 = time.perf_counter()
                now = loop.time()
                if now >= stop_at:
                    return
                writer.write(request)
                status, _ = await _read_response(reader)
                if now >= record_from:
                    latencies.append(time.perf_counter() - t0)
                    statuses[status] = statuses.get(status, 0) + 1
        finally:
            writer.close()

    await asyncio.gather(*(connection() for _ in range(connections)))
    lat = np.asarray(latencies)
    return {
        "requests": int(lat.size),
        "throughput_rps": lat.size / duration,
        "p50_ms": float(np.percentile(lat, 50) * 1e3) if lat.size else float("nan"),
        "p99_ms": float(np.percentile(lat, 99) * 1e3) if lat.size else float("nan"),
        "statuses": statuses,
    }


def load(port: int, request: bytes, connections: int, duration: float, warmup: float = 0.5) -> dict:
    try:
        import uvloop

        return uvloop.run(_load(port, request, connections, duration, warmup))
    except ImportError:
        return asyncio.run(_load(port, request, connections, duration, warmup))


# --------------------------------------------------------------------------- micro-benchmarks


def _time_us(fn, iters: int, repeats: int = 7) -> float:
    for _ in range(max(10, iters // 10)):
        fn()
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(iters):
            fn()
        runs.append((time.perf_counter() - t0) / iters * 1e6)
    return statistics.median(runs)


def stacked_forward_micro(bundle: Path) -> dict:
    """Batch 1, five 256x256 MLPs: loop over members vs torch.func.vmap vs baddbmm (ours)."""
    from torch.func import functional_call, stack_module_state

    torch.set_num_threads(1)
    b = load_bundle(bundle)
    ensemble = b.ensemble()
    members = [ensemble.member_policy(k) for k in range(ensemble.m)]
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
            "loop_us": _time_us(lambda: [m(obs) for m in members], 2000),
            "vmap_us": _time_us(lambda: vmapped(params, buffers, obs), 2000),
            "baddbmm_us": _time_us(lambda: ensemble(obs), 2000),
            "one_member_us": _time_us(lambda: members[0](obs), 2000),
        }
    return result


def codec_micro(bundle: Path) -> dict:
    """One (4, 84, 84) uint8 observation: client encode + server decode and validate, per codec."""
    from server.inference import parse_act
    from server.runtime import load as load_runtime

    loaded = load_runtime(bundle)
    obs = np.random.default_rng(0).integers(0, 256, size=(4, 84, 84), dtype=np.uint8)
    import msgpack

    def via_json() -> None:
        body = json.dumps({"observation": obs.tolist()}).encode()
        parse_act(decode(body, JSON), loaded, max_batch=1024)

    def via_msgpack() -> None:
        body = msgpack.packb({"observation": pack_array(obs)}, use_bin_type=True)
        parse_act(decode(body, MSGPACK), loaded, max_batch=1024)

    json_bytes = len(json.dumps({"observation": obs.tolist()}))
    mp_bytes = len(msgpack.packb({"observation": pack_array(obs)}, use_bin_type=True))
    reply = {
        "action": 3,
        "agreement": 1.0,
        "strategy": "majority_vote",
        "members": [0],
        "bundle": "x",
    }
    return {
        "json_us": _time_us(via_json, 30),
        "msgpack_us": _time_us(via_msgpack, 300),
        "json_bytes": json_bytes,
        "msgpack_bytes": mp_bytes,
        "reply_json_us": _time_us(lambda: encode(reply, JSON), 3000),
        "reply_msgpack_us": _time_us(lambda: encode(reply, MSGPACK), 3000),
    }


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
    parser.add_argument("--out", type=Path, default=RESULTS)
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
                    "POST", "/act", msgpack.packb({"observation": pack_array(image)}), MSGPACK
                ),
                1,
            ),
            "batching_on_c32": ("ours5", act, 32),
            "batching_off_c32": ("ours5_nobatch", act, 32),
        }
        runs: dict[str, list[dict]] = {name: [] for name in scenarios}
        for r in range(args.repeats):
            for name, (server, request, conns) in scenarios.items():
                result = load(servers[server].port, request, conns, args.duration)
                if set(result["statuses"]) != {200}:
                    raise RuntimeError(f"{name}: unexpected statuses {result['statuses']}")
                runs[name].append(result)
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
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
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
        "| scenario | req/s | p50 ms | p99 ms | p50 spread |",
        "|---|---:|---:|---:|---:|",
    ]
    for label, key in rows:
        r = s[key]
        lines.append(
            f"| {label} | {r['throughput_rps']:.0f} | {r['p50_ms']:.3f} | {r['p99_ms']:.3f} | "
            f"{r['p50_spread']:.0%} |"
        )
    lines += [
        "",
        "| comparison | result | target |",
        "|---|---:|---|",
        f"| /act 5 vs 1 member, p50 ratio | {sm['act5_vs_act1_p50_ratio']:.2f} | <= 1.2 |",
        f"| /act vs /healthz, p50 ratio | {sm['act_vs_healthz_p50_ratio']:.2f} | <= 1.6 |",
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
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
