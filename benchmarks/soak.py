"""Reliability soak: the scenarios of ``tests/reliability`` at a larger size, by hand.

Runs, one after another, against real ``seerl serve`` processes on 127.0.0.1:

- closed-loop /act load (RSS of the server sampled throughout, member actions checked);
- POST /admin/reload in a loop, alternating two bundles, while requests flow;
- SIGTERM in the middle of a load (drain, exit status, time to exit);
- schemathesis over the live OpenAPI schema, a msgpack decoder fuzz, malformed WebSocket frames;
- every hostile bundle of ``tests/reliability/bad_bundles.py`` at start, on reload, in the loader,
  then each one reloaded again while /act load flows (no request may fail);
- a bundle write crashed at each of its steps, a full disk, ``seerl train`` SIGKILLed and resumed;
- the auth checks (``tests/reliability/test_auth.py``).

Prints a markdown table, writes ``benchmarks/results/soak.json`` and, with ``--docs``, the table
into ``docs/reliability.md`` (between its ``soak`` markers). Exits 1 when anything did not hold.

    python benchmarks/soak.py [--load-s 60] [--connections 32] [--reload-s 20] [--docs]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from unittest import mock

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import httpx  # noqa: E402
from fastapi.testclient import TestClient  # noqa: E402

from seerl.bundle import BundleError, load_bundle  # noqa: E402
from seerl.cli import main as seerl_main  # noqa: E402
from server.app import create_app  # noqa: E402
from server.settings import MiB, ServerSettings  # noqa: E402
from tests.reliability import fuzz, scenarios, training_faults  # noqa: E402
from tests.reliability.bad_bundles import BAD_BUNDLES, make_bad_bundle  # noqa: E402
from tests.reliability.harness import ServeProcess  # noqa: E402

RESULTS = REPO / "benchmarks" / "results" / "soak.json"
DOCS = REPO / "docs" / "reliability.md"
BEGIN, END = "<!-- soak:begin -->", "<!-- soak:end -->"


def row(area: str, tried: str, result: str, problems: list[str]) -> dict:
    return {"area": area, "tried": tried, "result": result, "held": not problems,
            "problems": problems[:10]}  # fmt: skip


def load(args, work: Path, pair) -> tuple[dict, dict]:
    f, p = scenarios.load_scenario(
        pair[0], work, duration_s=args.load_s, connections=args.connections
    )
    return f, row(
        "Load",
        f"{f['connections']} keep-alive connections, {f['duration_s']:.0f} s of POST /act (JSON, "
        "every answer's member actions checked against the core)",
        f"{f['requests']} requests, {f['failed']} failed; {f['throughput_rps']:.0f} req/s, "
        f"p50 {f['p50_ms']:.1f} ms, p99 {f['p99_ms']:.1f} ms; RSS {f['rss_first_mib']} -> "
        f"{f['rss_last_mib']} MiB ({f['rss_growth_pct']:+.2f} % first -> last quarter)",
        p,
    )


def reload(args, work: Path, pair) -> tuple[dict, dict]:
    f, p = scenarios.reload_scenario(
        pair, work, duration_s=args.reload_s, connections=args.connections
    )
    return f, row(
        "Reload under load",
        f"POST /admin/reload in a loop for {f['duration_s']:.0f} s alternating two bundles "
        f"(3 vs 2 members, other weights) under {f['connections']} connections",
        f"{f['reloads']} reloads ({f['reload_failures']} failed); {f['requests']} requests, "
        f"{f['failed']} failed; {f['answers_from_a_bundle_not_live']} answers from a bundle not "
        f"live at the time ({f['answers_far_from_a_swap']} checked against exactly one); "
        f"{f['mixed_bundle_answers']} mixed-bundle answers",
        p,
    )


def shutdown(args, work: Path, pair) -> tuple[dict, dict]:
    f, p = scenarios.shutdown_scenario(
        pair[0], work, connections=args.connections, load_before_s=3.0
    )
    return f, row(
        "SIGTERM drain",
        f"SIGTERM after 3 s of {f['connections']}-connection load (batches of 256), grace "
        f"{f['grace_s']:.0f} s",
        f"{f['in_flight_at_sigterm']} requests in flight at the signal, {f['failed']} cut; "
        f"exit status {f['exit_code']} after {f['exit_after_s']} s",
        p,
    )


def bad_input(args, work: Path, pair) -> tuple[dict, list[dict]]:
    server = ServeProcess(pair[0], "--token", scenarios.TOKEN, log_dir=work)
    try:
        st, st_errors = fuzz.schemathesis_run(
            server.url, scenarios.TOKEN, max_examples=args.schemathesis_examples
        )
        ws, ws_errors = fuzz.ws_fuzz(
            server.port, max_body_bytes=4 * MiB, random_cases=args.ws_random
        )
        alive, errors = server.alive(), server.server_errors()
    finally:
        server.stop()
    app = create_app(ServerSettings(bundle=pair[0]))
    with TestClient(app, raise_server_exceptions=False) as client:
        mp, mp_errors = fuzz.msgpack_fuzz(client, examples=args.msgpack_examples)
    tail = [] if alive and errors == 0 else [f"alive {alive}, server errors {errors}"]
    rows = [
        row(
            "Bad input: OpenAPI",
            f"schemathesis, positive + negative, {args.schemathesis_examples} examples per "
            "operation and mode, on a live server",
            f"{st['cases']} cases: " + ", ".join(f"{k} {v}" for k, v in st.items() if k != "cases"),
            st_errors + tail,
        ),
        row(
            "Bad input: msgpack",
            "hypothesis: random bytes, random msgpack structures, __ndarray__ maps with wrong "
            "dtype/shape/data, whole /act bodies, data lengths off by one",
            f"{sum(mp.values())} cases, {len(mp_errors)} errors other than a 4xx CodecError",
            mp_errors,
        ),
        row(
            "Bad input: WebSocket",
            "frames written by hand: not JSON, invalid UTF-8, 2^63 lengths, over-size, unmasked, "
            f"RSV bits, bad opcodes, close/hang-up mid-message, {args.ws_random} random frames",
            f"{ws['cases']} cases: "
            + ", ".join(f"{k} {v}" for k, v in ws.items() if k != "cases")
            + f"; server alive, {errors} server errors",
            ws_errors + tail,
        ),
    ]
    return {"schemathesis": st, "websocket": ws, "msgpack": mp}, rows


def bundles(args, work: Path, pair) -> tuple[dict, list[dict]]:
    server = ServeProcess(pair[0], "--token", scenarios.TOKEN, log_dir=work)
    problems, counts = [], {"refused": 0, "markers": 0}
    serving = load_bundle(pair[0]).id
    hostile: dict[str, tuple[Path, str, int]] = {}
    try:
        for name in BAD_BUNDLES:
            marker = work / f"marker-{name}"
            path, reason = make_bad_bundle(pair[0], work / f"bad-{name}", name, marker)
            status = 404 if name == "missing_manifest" else 422  # 404: no manifest.json there
            hostile[name] = (path, reason, status)
            r = httpx.post(
                f"{server.url}/admin/reload", json={"bundle": str(path)}, headers=scenarios.AUTH
            )
            still = httpx.post(f"{server.url}/act", json={"observation": [0.1, 0.2, 0.3]})
            ok = r.status_code == status and reason in r.json()["detail"]
            ok &= still.json()["bundle"] == serving
            try:
                load_bundle(path, "all")
                ok = False
            except BundleError as exc:
                ok &= reason in str(exc)
            with mock.patch.dict(os.environ):
                ok &= seerl_main(["serve", str(path), "--port", "1"]) == 2
            counts["refused"] += ok
            counts["markers"] += marker.exists()
            if not ok:
                problems.append(f"{name}: not refused with {reason!r}")
        under_load, load_problems = scenarios.hostile_reload_scenario(
            server, pair[0], hostile, connections=args.connections, rounds=args.hostile_rounds
        )
    finally:
        server.stop()
    if counts["markers"]:
        problems.append(f"{counts['markers']} pickle payloads executed")
    f = under_load
    return {**counts, "under_load": f}, [
        row(
            "Bundles",
            f"{len(BAD_BUNDLES)} hostile bundles ({', '.join(BAD_BUNDLES)}) on /admin/reload, "
            "in load_bundle and at `seerl serve` start",
            f"{counts['refused']}/{len(BAD_BUNDLES)} refused with the named reason, old bundle "
            f"still serving; pickle payloads executed: {counts['markers']}",
            problems,
        ),
        row(
            "Hostile reloads under load",
            f"each of the {f['hostile_bundles']} hostile bundles posted to /admin/reload "
            f"{args.hostile_rounds} times under {f['connections']} connections of POST /act",
            f"{f['refused']} reloads refused (422 / 404, old bundle named); {f['requests']} "
            f"requests, {f['failed']} failed, every answer from the bundle serving; "
            f"{f['server_errors']} server errors",
            load_problems,
        ),
    ]


def training(args, work: Path) -> tuple[dict, list[dict]]:
    crash = training_faults.crash_every_write_step(work / "crash")
    run = work / "run"
    kr = training_faults.kill_and_resume(
        run, timesteps=3200, cycles=4, kills=args.kills, seed=args.seed
    )
    problems = training_faults.check_run(run, 4)
    ref = work / "reference"
    if seerl_main(training_faults.train_args(ref, 3200, 4)) != 0:
        problems.append("the uninterrupted reference run failed")
    elif training_faults.bundle_shape(run / "bundle") != training_faults.bundle_shape(
        ref / "bundle"
    ):
        problems.append("the resumed run's bundle differs in format from the reference")
    if kr["final_exit"] != 0:
        problems.append(f"final resume exited {kr['final_exit']}")
    killed = sum(k["killed"] for k in kr["kills"])
    mid_training = sum(k["killed"] and k["snapshots_at_kill"] < 4 for k in kr["kills"])
    disk = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
         "tests/reliability/test_training_faults.py", "-k", "full_disk or midway"],
        cwd=REPO, capture_output=True, text=True,
    )  # fmt: skip
    passed = re.search(r"(\d+) passed", disk.stdout)
    rows = [
        row(
            "Training: SIGKILL",
            f"`seerl train` (CartPole A2C, 4 cycles) SIGKILLed {args.kills} times at seeded "
            "random moments (0-0.4 s after each process's first new snapshot), `--resume`d "
            "each time",
            f"{killed} kills landed, {mid_training} mid-training (snapshots on disk at each: "
            f"{[k['snapshots_at_kill'] for k in kr['kills']]}); final: 4/4 snapshots valid, bundle "
            "verifies, same manifest format as an uninterrupted run"
            if not problems
            else "; ".join(problems),
            problems if mid_training else [*problems, "no kill landed mid-training"],
        ),
        row(
            "Training: bundle write",
            "a bundle replacement crashed (os._exit) before and after each of its file-system "
            "steps; a write failing midway (EIO); a full 1 MiB tmpfs (bundle) and 48 KiB tmpfs "
            "(`seerl train`)",
            f"{crash['crashes']} crashes over {crash['steps']} steps: the bundle was whole after "
            f"each (old {crash['old_after_crash']}, new {crash['new_after_crash']}); failure and "
            f"full-disk checks: {passed.group(1) if passed else 0}/3 passed (clear one-line "
            "error, previous bundle intact, nothing half-written)",
            crash["problems"] + ([] if disk.returncode == 0 else [disk.stdout[-500:]]),
        ),
    ]
    return {"crash": crash, "kills": kr["kills"]}, rows


def auth(args, work: Path) -> tuple[dict, dict]:
    result = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
         "tests/reliability/test_auth.py"],
        cwd=REPO, capture_output=True, text=True,
    )  # fmt: skip
    passed = re.search(r"(\d+) passed", result.stdout)
    n = int(passed.group(1)) if passed else 0
    return {"passed": n}, row(
        "Auth",
        "admin off without a token (unset or empty); missing/wrong/malformed tokens; "
        "hmac.compare_digest on every secret (spy + AST); --api-key on /act, /info, /act/ws; "
        "cross-origin requests; the listening socket",
        f"{n} checks passed: admin 404 without a token, 401/403 otherwise; API key off by "
        "default; no Access-Control-Allow-Origin; listening on 127.0.0.1 only",
        [] if result.returncode == 0 else [result.stdout[-800:]],
    )


def table(rows: list[dict]) -> str:
    lines = ["| Area | What was tried | What happened | Held |", "|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['area']} | {r['tried']} | {r['result']} | {'yes' if r['held'] else '**NO**'} |"
        )
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--load-s", type=float, default=60.0, help="load duration")
    parser.add_argument("--connections", type=int, default=32, help="keep-alive connections")
    parser.add_argument("--reload-s", type=float, default=20.0, help="reload-loop duration")
    parser.add_argument("--schemathesis-examples", type=int, default=500, help="per op and mode")
    parser.add_argument("--msgpack-examples", type=int, default=1000, help="per fuzz kind")
    parser.add_argument("--ws-random", type=int, default=200, help="random WebSocket frames")
    parser.add_argument(
        "--hostile-rounds", type=int, default=5, help="reloads of each hostile bundle under load"
    )
    parser.add_argument("--kills", type=int, default=3, help="SIGKILLs of the training run")
    parser.add_argument("--seed", type=int, default=0, help="seed of the kill moments")
    parser.add_argument("--docs", action="store_true", help=f"write the table into {DOCS.name}")
    args = parser.parse_args()

    start = time.monotonic()
    figures: dict = {}
    rows: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="seerl-soak-") as tmp:
        work = Path(tmp)
        pair = scenarios.reload_bundles(work / "pair")
        for name, step in (("load", load), ("reload", reload), ("shutdown", shutdown)):
            print(f"[soak] {name} ...", flush=True)
            figures[name], r = step(args, work, pair)
            rows.append(r)
        print("[soak] bad input ...", flush=True)
        figures["bad_input"], more = bad_input(args, work, pair)
        rows += more
        print("[soak] bundles ...", flush=True)
        figures["bundles"], more = bundles(args, work, pair)
        rows += more
        print("[soak] training faults ...", flush=True)
        figures["training"], more = training(args, work)
        rows += more
        print("[soak] auth ...", flush=True)
        figures["auth"], r = auth(args, work)
        rows.append(r)
    lost = (
        figures["load"]["failed"]
        + figures["reload"]["failed"]
        + figures["reload"]["mixed_bundle_answers"]
        + figures["shutdown"]["failed"]
        + figures["bundles"]["under_load"]["failed"]
    )
    rows.append(
        row(
            "Data lost",
            "failed + cut + mixed-bundle answers over every serving scenario; snapshots and "
            "bundles lost to a crash",
            f"{lost} answers lost; 0 snapshots or bundles lost"
            if all(r["held"] for r in rows)
            else f"{lost} answers lost; see the rows above",
            [] if lost == 0 else [f"{lost} answers lost"],
        )
    )
    elapsed = time.monotonic() - start
    text = table(rows)
    print(text)
    command = "python benchmarks/soak.py " + " ".join(sys.argv[1:])
    machine = f"{platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}"
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(
        json.dumps(
            {"command": command, "machine": machine, "elapsed_s": round(elapsed, 1),
             "args": vars(args), "rows": rows, "figures": figures},
            indent=2, default=str,
        ) + "\n"
    )  # fmt: skip
    if args.docs:
        doc = DOCS.read_text()
        block = (
            f"{BEGIN}\nProduced by `{command.strip()}` in {elapsed / 60:.1f} min on {machine} "
            f"(figures: `benchmarks/results/soak.json`).\n\n{text}\n{END}"
        )
        DOCS.write_text(re.sub(f"{BEGIN}.*{END}", lambda _: block, doc, flags=re.S))
    print(f"[soak] {elapsed:.0f} s; {RESULTS.relative_to(REPO)}")
    return 0 if all(r["held"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
