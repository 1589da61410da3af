"""Write ``benchmarks/README.md`` from ``benchmarks/results/*.json``: every table from the data.

    .venv/bin/python benchmarks/make_readme.py          # rewrite benchmarks/README.md
    .venv/bin/python benchmarks/make_readme.py --check  # exit 1 if the README is out of date

Nothing in the README is typed by hand except the prose around the tables, kept here; rerun a
benchmark, then this script, and the README follows. A results file that is missing leaves its
section saying so.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from seerl.atomic import write_text_atomic

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cnn_tables import cnn_tables
from der_tables import der_tables

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
README = HERE / "README.md"

SERVE_ROWS = [
    ("healthz_c1", "GET /healthz, 1 conn"),
    ("act5_c1", "/act 5 members, 1 conn"),
    ("act1_c1", "/act 1 member, 1 conn"),
    ("naive_c1", "naive FastAPI looping SB3 `predict` over 5 models, 1 conn"),
    ("ours_c16", "/act 5 members, 16 conns"),
    ("naive_c16", "naive SB3 loop, 16 conns"),
    ("batching_on_c32", "/act 5 members, 32 conns, micro-batching on"),
    ("batching_off_c32", "/act 5 members, 32 conns, micro-batching off"),
    ("cnn_json_c1", "/act (4,84,84) uint8, JSON"),
    ("cnn_msgpack_c1", "/act (4,84,84) uint8, msgpack"),
]

SERVE_TARGETS = [
    ("act5_vs_act1_p50_ratio", "/act 5 vs 1 member, p50 ratio", "≤ 1.2", lambda v: v <= 1.2),
    (
        "ours_vs_naive_throughput_c16",
        "ours / naive throughput at 16 connections",
        "≥ 3×",
        lambda v: v >= 3,
    ),
    (
        "codec_msgpack_vs_json_speedup",
        "msgpack vs JSON codec round trip, (4,84,84) uint8",
        "≥ 5×",
        lambda v: v >= 5,
    ),
    ("act_vs_healthz_p50_ratio", "/act vs /healthz, p50 ratio", "≤ 1.6", lambda v: v <= 1.6),
    ("act_vs_healthz_server_cpu_ratio", "/act vs /healthz, server CPU per request", "—", None),
    ("batching_on_vs_off_throughput_c32", "micro-batching on / off, 32 connections", "—", None),
]

FORWARD_ROWS = [
    ("loop_us", "loop over members"),
    ("vmap_us", "`torch.func.vmap`"),
    ("baddbmm_us", "`baddbmm` on stacked weights (ours)"),
    ("one_member_us", "one member"),
    ("baddbmm_cold_cache_us", "`baddbmm`, right after reading 16 MB (cold caches)"),
]


def _load(name: str) -> dict[str, Any] | None:
    path = RESULTS / name
    return json.loads(path.read_text()) if path.is_file() else None


def _missing(name: str) -> str:
    return f"_No `results/{name}` yet: run the benchmark to fill this section._\n"


def serve_section() -> str:
    data = _load("serve.json")
    out = ["## Serving (`serve_bench.py`, `serve_micro.py`)", ""]
    if data is None:
        return "\n".join(out) + "\n" + _missing("serve.json")
    out += [
        "Real uvicorn servers on 127.0.0.1, a raw keep-alive asyncio load client, interleaved "
        f"repeats ({data['settings'].get('repeats')}), medians. Five SAC members with 256x256 "
        "MLPs, Pendulum-sized observations unless noted. *p50 spread* is (max − min) / median of "
        "the repeats' p50: the machine's noise. *Server CPU* is the server process's user + "
        "system time over the requests it answered.",
        "",
        "| scenario | req/s | p50 ms | p99 ms | p50 spread | server CPU µs/request |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for key, label in SERVE_ROWS:
        row = data["scenarios"].get(key)
        if row is None:
            continue
        cpu = row.get("server_cpu_us_per_request")
        out.append(
            f"| {label} | {row['throughput_rps']:.0f} | {row['p50_ms']:.3f} | "
            f"{row['p99_ms']:.3f} | {100 * row.get('p50_spread', 0):.0f} % | "
            f"{'—' if cpu is None else f'{cpu:.0f}'} |"
        )
    out += ["", "| comparison | measured | target |", "|---|---:|---|"]
    summary = data.get("summary", {})
    for key, label, target, ok in SERVE_TARGETS:
        if key not in summary:
            continue
        value = summary[key]
        mark = "" if ok is None else (" ✓" if ok(value) else " ✗")
        out.append(f"| {label} | {value:.2f} | {target}{mark} |")
    forward = data.get("stacked_forward_batch1_us")
    if forward:
        out += ["", "Stacked forward at batch 1, five 256x256 MLPs:", "", "| variant | µs |"]
        out.append("|---|---:|")
        out += [f"| {label} | {forward[k]:.0f} |" for k, label in FORWARD_ROWS if k in forward]
    machine = data.get("machine", {})
    out += [
        "",
        f"Machine: {machine.get('cpus')} CPUs, torch {machine.get('torch')}, "
        f"load average {machine.get('loadavg_1m_before', 0):.2f} before / "
        f"{machine.get('loadavg_1m_after', 0):.2f} after.",
    ]
    return "\n".join(out) + "\n"


def backends_table(data: dict[str, Any]) -> str:
    """The torch vs ONNX Runtime tables of ``results/serve_backends.json``."""
    lines = [
        "| members | batch | conns | torch req/s | onnx req/s | onnx / torch | torch p50 ms | "
        "onnx p50 ms | server CPU µs/request, torch / onnx |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    s = data["scenarios"]
    for tail, r in data["ratios"].items():
        t, o = s[f"torch_{tail}"], s[f"onnx_{tail}"]
        m, batch, conns = (int(part[1:]) for part in tail.split("_"))
        lines.append(
            f"| {m} | {batch} | {conns} | {t['throughput_rps']:.0f} | {o['throughput_rps']:.0f} | "
            f"{r['throughput_onnx_over_torch']:.2f} | {t['p50_ms']:.3f} | {o['p50_ms']:.3f} | "
            f"{t['server_cpu_us_per_request']:.0f} / {o['server_cpu_us_per_request']:.0f} |"
        )
    lines += [
        "",
        "| the fused forward alone, in process | torch µs | ONNX Runtime µs | torch / onnx |",
        "|---|---:|---:|---:|",
    ]
    exports = []
    for key, f in data["forward_us"].items():
        m = int(key[1:])
        for batch in (1, 32):
            t, o = f[f"torch_b{batch}_us"], f[f"onnx_b{batch}_us"]
            label = f"{m} member{'s' if m > 1 else ''}, batch {batch}"
            lines.append(f"| {label} | {t:.0f} | {o:.0f} | {t / o:.2f} |")
        exports.append(f"{f['onnx_export_s']:.1f} s ({m} member{'s' if m > 1 else ''})")
    lines += ["", f"Exporting the stack at load, `--backend onnx` only: {', '.join(exports)}."]
    return "\n".join(lines)


def backends_section() -> str:
    data = _load("serve_backends.json")
    out = ["## Serving backends: torch vs ONNX Runtime (`serve_bench.py --backends`)", ""]
    if data is None:
        return "\n".join(out) + "\n" + _missing("serve_backends.json")
    machine = data["machine"]
    out += [
        "`seerl serve --backend torch` and `--backend onnx` side by side: 1 and 5 SAC members "
        "(256x256), batch 1 and 32, 1 and 16 connections, "
        f"{data['settings']['repeats']} interleaved repeats x {data['settings']['duration_s']} s "
        "(the backends' order alternating), medians; one thread each. The strategy (average) "
        "and everything else of the request are the same code on both; their answers differ by "
        f"{data['max_action_diff_torch_vs_onnx']:.1e} at most. The Serving table above ran the "
        "torch forward.",
        "",
        backends_table(data),
        "",
        f"Throughput onnx / torch, geometric mean over the {len(data['ratios'])} scenarios: "
        f"**{data['throughput_onnx_over_torch_geomean']:.2f}**; p50 lower with onnx in "
        f"{sum(r['p50_torch_over_onnx'] > 1 for r in data['ratios'].values())} of them. The "
        "forward is a small part of a request (the rest is the same Python on both), so the "
        "forward's own gain shrinks to this. On these numbers `seerl serve --backend auto` "
        "(the default) runs onnx when the `onnx` extra is installed. Machine: "
        f"{machine['cpus']} CPUs, "
        f"torch {machine['torch']}, onnxruntime {machine['onnxruntime']}, load average "
        f"{machine['loadavg_1m_before']:.2f} before / {machine['loadavg_1m_after']:.2f} after.",
    ]
    return "\n".join(out) + "\n"


def control_rate_table(data: dict[str, Any]) -> str:
    """The table of ``results/control_rate.json``."""
    labels = {
        "http": "HTTP (msgpack)",
        "websocket": "WebSocket session",
        "local_onnx": "local ONNX graph",
    }
    lines = [
        "| transport | rate | action latency p50 ms | p99 ms | max ms | missed deadlines |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for run in data["runs"].values():
        lines.append(
            f"| {labels.get(run['transport'], run['transport'])} | {run['rate_hz']:g} Hz | "
            f"{run['p50_ms']:.3f} | {run['p99_ms']:.3f} | {run['max_ms']:.2f} | "
            f"{run['missed']} / {run['ticks']} ({100 * run['missed_share']:.1f} %) |"
        )
    return "\n".join(lines)


def control_rate_section() -> str:
    data = _load("control_rate.json")
    out = ["## A fixed-rate control loop (`control_rate.py`)", ""]
    if data is None:
        return "\n".join(out) + "\n" + _missing("control_rate.json")
    machine = data["machine"]
    out += [
        f"{data['env']} stepped by the shipped `{data['bundle']}` at each rate for "
        f"{data['settings']['seconds']:g} s per transport: tick k starts at t0 + k/rate, takes the "
        "observation, gets the ensemble's action (its latency is timed) and steps the env; a "
        "tick misses its deadline when the action comes after t0 + (k+1)/rate. A real "
        f"`seerl serve` ({data['server_backend']} forward) on 127.0.0.1 answers HTTP and the "
        "WebSocket; the local ONNX graph is `SeerlClient(url, local=True)`, fetched once from "
        "`GET /model.onnx` (its /info check runs in a background thread every second). The loop "
        "sleeps between ticks.",
        "",
        control_rate_table(data),
        "",
        "A tick can miss its deadline with a fast action (the local graph's slowest is well "
        "under the 2 ms period): the loop's sleep wakes late on a busy machine, and the env step "
        "shares the period. Latencies at 100 Hz are higher than at 500 Hz for every transport; "
        "not measured why, caches and CPU cooled by 10 ms of sleep are the likely reason.",
        "",
        f"Machine: {machine['cpus']} CPUs, shared with other work: load average "
        f"{machine['loadavg_1m_before']:.2f} before / {machine['loadavg_1m_after']:.2f} after.",
    ]
    return "\n".join(out) + "\n"


def client_loop_section() -> str:
    data = _load("client_loop.json")
    out = ["## A client stepping an env (`client_loop.py`)", ""]
    if data is None:
        return "\n".join(out) + "\n" + _missing("client_loop.json")
    labels = {"http": "HTTP (msgpack)", "websocket": "WebSocket session", "local": "in-process"}
    out += [
        f"One control loop stepping {data['env']} with the ensemble of `{Path(data['bundle']).name}` "
        f"(members {data['members']}, strategy {data['strategy']}), {data['steps']} steps per "
        f"round, {data['repeats']} interleaved rounds per transport, medians; a real `seerl serve` "
        "on 127.0.0.1 for the first two, the same bundle in the client's process for the last "
        "(one torch thread each).",
        "",
        "| transport | env steps/s (with env.step) | ensemble calls/s | vs in-process |",
        "|---|---:|---:|---:|",
    ]
    for name, row in data["rows"].items():
        out.append(
            f"| {labels.get(name, name)} | {row['steps_per_s']:.0f} | "
            f"{row['act_calls_per_s']:.0f} | {row['vs_local']:.2f} |"
        )
    return "\n".join(out) + "\n"


def cnn_section() -> str:
    data = _load("serve_cnn.json")
    out = ["## Serving a CNN ensemble (`serve_cnn.py`)", ""]
    if data is None:
        return "\n".join(out) + "\n" + _missing("serve_cnn.json")
    machine = data["machine"]
    out += [
        f"A real {data['env']} run (`seerl train ... --algo a2c`, RL Zoo's atari preset, Nature-CNN "
        "members) served as bundles of its last 1, 3 and 5 snapshots (`seerl select --selector "
        "last-m`), micro-batching on and off: `POST /act` with one (4, 84, 84) uint8 stacked "
        "frame from the env in a msgpack body, `majority_vote`, "
        f"{data['settings']['repeats']} interleaved repeats × {data['settings']['duration_s']} s, "
        "medians. A server runs one fused forward of every member it loaded: the members' convs "
        "run as one conv with m times the filters, then grouped convs, but their arithmetic is m "
        "times one member's, and a Nature CNN's time is mostly arithmetic (a batch-1 MLP's is "
        "mostly overhead), so the cost grows with the members here.",
        "",
    ]
    out += cnn_tables(data)
    out += [
        "",
        f"Machine: {machine['cpus']} CPUs, 1-min load average {machine['loadavg_1m_before']:.2f} "
        f"before / {machine['loadavg_1m_after']:.2f} after.",
    ]
    return "\n".join(out) + "\n"


def training_section() -> str:
    out = ["## Training overhead (`train_overhead.py`, `train_instructions.py`)", ""]
    cyclic = _load("train_overhead_cyclic.json")
    if cyclic is None:
        out.append(_missing("train_overhead_cyclic.json"))
    else:
        out += [
            "The same SB3 learner, seed, steps and hyperparameters, plain vs under SEERL (Eq. 1 "
            "schedule, snapshots with resume state, the K = 10,000 reservoir, progress.csv); "
            f"{cyclic.get('repeats')} repeats, one torch thread, every run in a fresh process, "
            "the order of the sides rotated per repeat; medians of the per-repeat CPU-time ratios "
            "with 95 % bootstrap intervals. *Plain on Eq. 1* is the plain learner given exactly "
            "the rates of the SEERL run; *plain vs plain* times the plain learner twice per "
            "repeat: the measurement's own noise.",
            "",
            cyclic["table"].strip(),
            "",
        ]
    rows = [d for d in (_load(f"train_instructions_{a}.json") for a in ("a2c", "ppo")) if d]
    if not rows:
        out.append(_missing("train_instructions_<algo>.json"))
    else:
        out += [
            "Wall-clock noise on a shared 2-core VM is several times a 3 % effect; executed "
            "instructions (valgrind's callgrind, both sides at two lengths so start-up cancels) "
            "are not:",
            "",
            "| case | instr./env step, plain on Eq. 1 | SEERL | per step | SEERL's fixed cost "
            "| overhead at T |",
            "|---|---:|---:|---:|---:|---:|",
        ]
        for d in rows:
            per = d["per_env_step"]
            out.append(
                f"| {d['case']} | {per['cyclic']:,.0f} | {per['seerl']:,.0f} | "
                f"{d['per_step_overhead_pct']:+.2f} % | "
                f"{d['fixed_overhead_instructions'] / 1e6:.0f} M instr. "
                f"(~{d['fixed_in_env_steps_of_the_plain_learner']:.0f} env steps) | "
                f"{d['total_overhead_at_pct']:+.2f} % at {d['at_steps']:,} |"
            )
        out += ["", "Instructions are not time (a cache miss costs many of them)."]
    return "\n".join(out) + "\n"


def selection_section() -> str:
    data = _load("selection.json")
    out = ["## Selection cost (`selection_bench.py`)", ""]
    if data is None:
        return "\n".join(out) + "\n" + _missing("selection.json")
    out += [
        "Each case's rows come from one run of the benchmark (`--cases` re-measures one case and "
        "keeps the others), which times the selection and the training steps/s behind one cycle "
        "side by side, so a loaded machine slows both.",
        "",
        "| case | M | K | selection s | one training cycle s | share of a cycle |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for r in data["rows"]:
        out.append(
            f"| {r['case']} | {r['M']} | {r['K']:,} | {r['selection_s']:.1f} | "
            f"{r['cycle_s']:.0f} | {100 * r['ratio']:.2f} % |"
        )
    return "\n".join(out) + "\n"


def decision_section() -> str:
    data = _load("decision.json")
    out = ["## Measured returns and the decision (`decision_cost.py`)", ""]
    if data is None:
        return "\n".join(out) + "\n" + _missing("decision.json")
    out += [
        "One real SEERL run per case with the shipped defaults (10 measuring episodes per "
        "snapshot, 20 decision and 20 confirmation episodes), the costs read from what the run "
        "records; the learner's own time is measured in the same process, so the shares compare "
        "numbers taken side by side.",
        "",
        "| case | T | measuring: env steps, s | decision: candidates x D, env steps, s "
        "| learning s | measuring / learning | decision / learning |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in data["rows"]:
        out.append(
            f"| {r['case']} | {r['timesteps']:,} | {r['measure_env_steps']:,}, "
            f"{r['measure_s']:.1f} | {r['candidates']} x {r['decide_episodes']}, "
            f"{r['decision_env_steps']:,}, {r['decision_s']:.1f} | {r['learn_s']:.1f} "
            f"| {100 * r['measure_share_of_learning']:.1f} % "
            f"| {100 * r['decision_share_of_learning']:.1f} % |"
        )
    return "\n".join(out) + "\n"


def ray_section() -> str:
    data = _load("ray.json")
    out = ["## Ray Serve (`ray_bench.py`)", ""]
    if data is None:
        return "\n".join(out) + "\n" + _missing("ray.json")
    out += ["| scenario | req/s | p50 ms | p99 ms |", "|---|---:|---:|---:|"]
    for key, row in data["scenarios"].items():
        out.append(
            f"| {key} | {row['throughput_rps']:.0f} | {row['p50_ms']:.2f} | {row['p99_ms']:.2f} |"
        )
    out += [
        "",
        "On a 2-core machine the Ray proxy hop has no spare core to run on; see `docs/ray.md`.",
    ]
    return "\n".join(out) + "\n"


def der_section() -> str:
    """The 100k data-efficient Rainbow run of ``results/train_der.json``."""
    data = _load("train_der.json")
    out = ["## A 100k-step Atari run (`train_der.py`)", ""]
    if data is None:
        return "\n".join(out) + "\n" + _missing("train_der.json")
    case = data["case"]
    out += [
        f"Rainbow with DER's settings on {case['env']}: {case['warmup']} warm-up steps, then "
        f"{case['updates']} steps with one update each, one torch thread; the projection is the "
        "measured per-step costs over 100k steps, the bound a plain torch loop over the same "
        "networks (update at batch 32 and one action; no env, no replay).",
        "",
        *der_tables(data),
    ]
    return "\n".join(out) + "\n"


def wire_section() -> str:
    """msgspec against json + msgpack-python, ``results/wire_codecs.json``."""
    data = _load("wire_codecs.json")
    out = ["## The wire codecs (`wire_codecs.py`)", ""]
    if data is None:
        return "\n".join(out) + "\n" + _missing("wire_codecs.json")
    versions = data["versions"]
    out += [
        f"`seerl.wire` (msgspec {versions['msgspec']}) against the standard library's `json` "
        f"with msgpack-python {'.'.join(map(str, versions['msgpack']))}, the codecs the server "
        "and the clients wrote by hand before; median µs of 7 repeats, one thread, the same "
        "Python values out of both.",
        "",
        "| case | json + msgpack-python µs | seerl.wire µs | speed-up |",
        "|---|---:|---:|---:|",
    ]
    for name, r in data["cases"].items():
        out.append(
            f"| {name} | {r['stdlib_us']:.1f} | {r['msgspec_us']:.1f} | {r['speedup']:.2f}× |"
        )
    return "\n".join(out) + "\n"


def render() -> str:
    parts = [
        "# Benchmarks",
        "",
        "Generated by `benchmarks/make_readme.py` from `benchmarks/results/*.json`; do not edit "
        "by hand. Each benchmark compares its sides in one run (ratios, not absolute times: the "
        "machines are noisy); rerun one with `.venv/bin/python benchmarks/<name>.py`, then this "
        "script.",
        "",
        serve_section(),
        backends_section(),
        client_loop_section(),
        wire_section(),
        cnn_section(),
        control_rate_section(),
        training_section(),
        der_section(),
        selection_section(),
        decision_section(),
        ray_section(),
    ]
    return "\n".join(parts).rstrip() + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="fail if README.md is stale")
    args = parser.parse_args(argv)
    text = render()
    if args.check:
        current = README.read_text() if README.is_file() else ""
        if current != text:
            print(f"{README} is out of date: run benchmarks/make_readme.py", file=sys.stderr)
            return 1
        return 0
    write_text_atomic(README, text)
    print(f"wrote {README}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
