"""The serving scenarios of the reliability suite, sized by the caller (CI test or soak).

Each returns a plain dict of figures and the list of what went wrong (empty when everything held),
so ``tests/reliability`` asserts on it and ``benchmarks/soak.py`` tabulates it.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
import torch

from seerl.bundle import load_bundle
from tests.factories import make_bundle
from tests.reliability.harness import (
    LoadReport,
    ServeProcess,
    drive,
    http_request,
    logged_tracebacks,
)

TOKEN = "reliability-admin-token"
AUTH = {"authorization": f"Bearer {TOKEN}"}
POOL = 64  # distinct observations the load cycles through


@dataclass(frozen=True)
class Expected:
    """What a bundle answers, computed by the core: member actions for every pool observation."""

    bundle_id: str
    members: list[int]
    member_actions: np.ndarray  # (members, POOL, act_dim), deterministic


def reload_bundles(root: Path) -> tuple[Path, Path]:
    """Two bundles on the same spaces that no answer can confuse: other weights, 3 vs 2 members."""
    a = make_bundle(root / "bundle-a", "squashed_gaussian", m_total=5, selected=(2, 3, 4), seed=0)
    b = make_bundle(root / "bundle-b", "squashed_gaussian", m_total=4, selected=(0, 1), seed=7)
    return a, b


def observation_pool(seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(POOL, 3)).astype(np.float32)


def expected_answers(bundle: Path, pool: np.ndarray) -> Expected:
    loaded = load_bundle(bundle)
    with torch.inference_mode():
        out = loaded.ensemble()(torch.as_tensor(pool))
    return Expected(loaded.id, loaded.member_indices, out.action.numpy())


def act_requests(pool: np.ndarray, headers: dict[str, str] | None = None) -> list[bytes]:
    """One pre-encoded POST /act (JSON, member actions asked for) per pool observation."""
    hdrs = {"content-type": "application/json", **(headers or {})}
    return [
        http_request(
            "POST",
            "/act",
            json.dumps({"observation": obs.tolist(), "return_members": True}).encode(),
            hdrs,
        )
        for obs in pool
    ]


def _run(coro):
    return asyncio.run(coro)


# --- load ----------------------------------------------------------------------------------------


def load_scenario(
    bundle: Path,
    log_dir: Path,
    *,
    duration_s: float,
    connections: int,
    warmup_s: float = 2.0,
) -> tuple[dict, list[str]]:
    """Closed-loop /act load against a real ``seerl serve``; RSS sampled throughout."""
    expected = expected_answers(bundle, observation_pool())
    requests = act_requests(observation_pool())

    def make(k: int, seq: int) -> tuple[bytes, object]:
        i = (k * 7 + seq) % POOL
        return requests[i], i

    def check(i, sent, done, status, body) -> str | None:
        answer = json.loads(body)
        if answer.get("bundle") != expected.bundle_id:
            return f"bundle {answer.get('bundle')!r}, expected {expected.bundle_id}"
        got = np.asarray(answer["member_actions"], dtype=np.float32)
        if not np.allclose(got, expected.member_actions[:, i], rtol=1e-4, atol=1e-5):
            return f"member actions {got.tolist()} differ from the core's"
        return None

    server = ServeProcess(bundle, log_dir=log_dir)
    problems: list[str] = []
    try:
        # Warm-up first: allocator arenas and caches grow while concurrency ramps up; the memory
        # question is whether it keeps growing under steady load, measured after this.
        _run(drive(server.port, duration_s=warmup_s, connections=connections, make_request=make))
        report = _run(
            drive(
                server.port,
                duration_s=duration_s,
                connections=connections,
                make_request=make,
                check=check,
                rss_pid=server.pid,
            )
        )
        if server.server_errors():
            problems.append(f"server errors: {server.server_errors()}")
        if not server.alive():
            problems.append("server not answering after the load")
    finally:
        code = server.stop()
    figures = report.summary()
    figures["exit_code"] = code
    problems += report.failures
    if report.failed:
        problems.append(f"{report.failed} failed requests")
    if report.requests < connections:
        problems.append(f"only {report.requests} requests sent")
    if figures["rss_growth_pct"] is None or figures["rss_growth_pct"] >= 5.0:
        problems.append(f"RSS grew {figures['rss_growth_pct']} % (first -> last quarter)")
    return figures, problems


# --- reload under load ---------------------------------------------------------------------------


@dataclass
class Swap:
    sent: float
    answered: float
    bundle_id: str


def allowed_ids(timeline: list[Swap], initial: str, sent: float, answered: float) -> set[str]:
    """Bundle ids a request in flight over [sent, answered] may carry.

    The one live when it was sent (the last reload answered before), plus any reload in progress
    during its flight; never one whose reload had not been sent before the answer came back.
    """
    live = initial
    allowed = set()
    for swap in timeline:
        if swap.answered <= sent:
            live = swap.bundle_id
        elif swap.sent < answered:
            allowed.add(swap.bundle_id)
    return allowed | {live}


def reload_scenario(
    bundles: tuple[Path, Path],
    log_dir: Path,
    *,
    duration_s: float,
    connections: int,
    pause_s: float = 0.05,
) -> tuple[dict, list[str]]:
    """POST /admin/reload in a loop (alternating two bundles) while /act requests flow."""
    pool = observation_pool(1)
    expected = {e.bundle_id: e for e in (expected_answers(b, pool) for b in bundles)}
    ids = list(expected)
    requests = act_requests(pool)
    answers: list[tuple[float, float, str, int, bool]] = []  # sent, answered, id, obs, members ok

    def make(k: int, seq: int) -> tuple[bytes, object]:
        i = (k * 5 + seq) % POOL
        return requests[i], i

    def check(i, sent, done, status, body) -> str | None:
        answer = json.loads(body)
        bundle_id = answer.get("bundle")
        known = expected.get(bundle_id)
        if known is None:
            return f"unknown bundle id {bundle_id!r}"
        got = np.asarray(answer["member_actions"], dtype=np.float32)
        ok = (
            answer["members"] == known.members
            and got.shape[0] == len(known.members)
            and np.allclose(got, known.member_actions[:, i], rtol=1e-4, atol=1e-5)
        )
        answers.append((sent, done, bundle_id, i, ok))
        return None if ok else f"mixed answer: members {answer['members']} under {bundle_id}"

    server = ServeProcess(bundles[0], "--token", TOKEN, log_dir=log_dir)
    timeline: list[Swap] = []
    reload_failures: list[str] = []
    stop = threading.Event()

    def reload_loop() -> None:
        with httpx.Client(base_url=server.url, headers=AUTH, timeout=30) as client:
            k = 1
            while not stop.is_set():
                target = bundles[k % 2]
                sent = time.monotonic()
                r = client.post("/admin/reload", json={"bundle": str(target)})
                answered = time.monotonic()
                if r.status_code != 200:
                    reload_failures.append(f"reload {k}: HTTP {r.status_code} {r.text[:200]}")
                else:
                    timeline.append(Swap(sent, answered, r.json()["bundle"]))
                k += 1
                time.sleep(pause_s)

    problems: list[str] = []
    try:
        reloader = threading.Thread(target=reload_loop, daemon=True)
        reloader.start()
        report: LoadReport = _run(
            drive(
                server.port,
                duration_s=duration_s,
                connections=connections,
                make_request=make,
                check=check,
                rss_pid=server.pid,
            )
        )
        stop.set()
        reloader.join(timeout=60)
        if server.server_errors():
            problems.append(f"server errors: {server.server_errors()}")
    finally:
        stop.set()
        server.stop()
    initial = expected_answers(bundles[0], pool).bundle_id
    out_of_time = strict = 0
    for sent, done, bundle_id, _, _ in answers:
        allowed = allowed_ids(timeline, initial, sent, done)
        strict += len(allowed) == 1
        if bundle_id not in allowed:
            out_of_time += 1
            if out_of_time <= 5:
                problems.append(f"answer at {sent:.3f}-{done:.3f} from {bundle_id}, live {allowed}")
    mixed = sum(not ok for *_, ok in answers)
    problems += report.failures + reload_failures
    if report.failed:
        problems.append(f"{report.failed} failed requests")
    if out_of_time:
        problems.append(f"{out_of_time} answers from a bundle not live at the time")
    if len(timeline) < 4:
        problems.append(f"only {len(timeline)} reloads")
    seen = {bundle_id for _, _, bundle_id, _, _ in answers}
    if seen != set(ids):
        problems.append(f"answers came from {seen}, expected both of {ids}")
    figures = report.summary()
    figures.update(
        reloads=len(timeline),
        reload_failures=len(reload_failures),
        answers_checked=len(answers),
        answers_far_from_a_swap=strict,
        answers_from_a_bundle_not_live=out_of_time,
        mixed_bundle_answers=mixed,
    )
    return figures, problems


# --- hostile reloads under load ------------------------------------------------------------------


def hostile_reload_scenario(
    server: ServeProcess,
    serving: Path,
    hostile: dict[str, tuple[Path, str, int]],
    *,
    connections: int,
    rounds: int = 1,
    max_s: float = 300.0,
) -> tuple[dict, list[str]]:
    """Every hostile bundle (name -> (path, reason, status)) posted to /admin/reload ``rounds``
    times over on the running ``server`` (which serves ``serving``, with the admin token) while
    /act load flows. Each reload must answer ``status`` (422: "bundle refused, still serving
    ID: ...", 404: no manifest) with the reason, and every /act answer must come from the bundle
    serving, with the core's member actions. The load stops once the reloads are done."""
    pool = observation_pool(2)
    expected = expected_answers(serving, pool)
    requests = act_requests(pool)
    problems: list[str] = []
    answers_checked = refused = 0

    def make(k: int, seq: int) -> tuple[bytes, object]:
        i = (k * 3 + seq) % POOL
        return requests[i], i

    def check(i, sent, done, status, body) -> str | None:
        nonlocal answers_checked
        answers_checked += 1
        answer = json.loads(body)
        if answer.get("bundle") != expected.bundle_id:
            return f"bundle {answer.get('bundle')!r}, expected {expected.bundle_id}"
        got = np.asarray(answer["member_actions"], dtype=np.float32)
        if not np.allclose(got, expected.member_actions[:, i], rtol=1e-4, atol=1e-5):
            return f"member actions {got.tolist()} differ from the core's"
        return None

    async def run() -> LoadReport:
        nonlocal refused
        stop = asyncio.Event()

        async def reload_all() -> None:
            nonlocal refused
            try:
                async with httpx.AsyncClient(base_url=server.url, headers=AUTH, timeout=60) as c:
                    await asyncio.sleep(0.3)  # the load is flowing before the first reload
                    for k in range(rounds):
                        for name, (path, reason, status) in hostile.items():
                            r = await c.post("/admin/reload", json={"bundle": str(path)})
                            detail = r.json().get("detail", "")
                            head = (
                                f"bundle refused, still serving {expected.bundle_id}: "
                                if status == 422
                                else f"still serving {expected.bundle_id}"
                            )
                            if r.status_code == status and head in detail and reason in detail:
                                refused += 1
                            else:
                                problems.append(
                                    f"round {k} {name}: HTTP {r.status_code} {r.text[:300]}"
                                )
                    await asyncio.sleep(0.3)
            finally:
                stop.set()

        reloads = asyncio.create_task(reload_all())
        report = await drive(
            server.port,
            duration_s=max_s,
            connections=connections,
            make_request=make,
            check=check,
            stop=stop,
        )
        await reloads
        return report

    report = _run(run())
    problems += report.failures
    if report.failed:
        problems.append(f"{report.failed} failed requests")
    errors = server.server_errors()
    if errors:
        problems.append(f"server errors: {errors}")
    figures = report.summary()
    figures.update(
        hostile_bundles=len(hostile),
        refused=refused,
        answers_checked=answers_checked,
        server_errors=errors,
    )
    return figures, problems


# --- SIGTERM drain -------------------------------------------------------------------------------


def shutdown_scenario(
    bundle: Path,
    log_dir: Path,
    *,
    connections: int,
    load_before_s: float,
    grace_s: float = 10.0,
    batch: int = 256,
) -> tuple[dict, list[str]]:
    """SIGTERM in the middle of a load: every request sent before it is answered in full, and the
    process exits 0 within the grace period. Requests are batches so that many are in flight."""
    rng = np.random.default_rng(3)
    body = json.dumps({"observations": rng.normal(size=(batch, 3)).tolist()}).encode()
    raw = http_request("POST", "/act", body, {"content-type": "application/json"})
    server = ServeProcess(
        bundle,
        "--batching",
        "off",
        log_dir=log_dir,
        env={"SEERL_DRAIN_TIMEOUT_S": str(grace_s)},
    )
    report = LoadReport()
    stop = asyncio.Event()
    signalled: list[float] = []

    async def run() -> LoadReport:
        async def terminate() -> None:
            await asyncio.sleep(load_before_s)
            # No await between these lines: nothing is sent after the flag, and everything counted
            # as pending was written to the socket before the signal.
            stop.set()
            report.in_flight_at_stop = report.pending
            os.kill(server.pid, signal.SIGTERM)
            signalled.append(time.monotonic())

        killer = asyncio.create_task(terminate())
        result = await drive(
            server.port,
            duration_s=load_before_s + 120,
            connections=connections,
            make_request=lambda k, seq: (raw, None),
            stop=stop,
            report=report,
        )
        await killer
        return result

    problems: list[str] = []
    try:
        _run(run())
        code = server.proc.wait(timeout=grace_s + 20)
        exited_after = time.monotonic() - signalled[0]
    finally:
        server.stop()
    figures = report.summary()
    figures.update(
        in_flight_at_sigterm=report.in_flight_at_stop,
        exit_code=code,
        exit_after_s=round(exited_after, 2),
        grace_s=grace_s,
    )
    problems += report.failures
    if report.failed:
        problems.append(f"{report.failed} requests cut by the shutdown")
    if report.in_flight_at_stop == 0:
        problems.append("no request was in flight at SIGTERM: the drain was not exercised")
    if code != 0:
        problems.append(f"exit status {code}, expected 0")
    if exited_after > grace_s:
        problems.append(f"exited {exited_after:.1f} s after SIGTERM, grace {grace_s} s")
    if logged_tracebacks(server.log()):
        problems.append("traceback in the server log")
    return figures, problems
