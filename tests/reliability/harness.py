"""What the reliability suite and ``benchmarks/soak.py`` share: a real ``seerl serve`` subprocess,
its resident memory, and a keep-alive HTTP/1.1 load client over raw asyncio streams.

All traffic goes to 127.0.0.1 and is bounded in time and connections. The client is hand-written
(as in ``benchmarks/serve_bench.py``): an httpx client would saturate the two cores before the
server does, and a raw client also shows exactly which request was cut and when.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np

from tests.servers import HOST, REPO, ServerProcess, free_port  # noqa: F401 (shared names)


def rss_kib(pid: int) -> int:
    """Resident memory of a process (VmRSS of /proc/PID/status), in KiB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise RuntimeError(f"no VmRSS for pid {pid}")


def listening_addresses(port: int) -> list[str]:
    """Local IPv4/IPv6 addresses with a socket in LISTEN state on ``port`` (from /proc/net/tcp*)."""
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        if not Path(table).exists():
            continue
        for line in Path(table).read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            address, hex_port = local.split(":")
            if state == "0A" and int(hex_port, 16) == port:  # 0A = TCP_LISTEN
                if len(address) == 8:  # IPv4, little-endian hex
                    found.append(socket.inet_ntoa(bytes.fromhex(address)[::-1]))
                else:
                    found.append(f"ipv6:{address}")
    return found


# uvicorn answers a text frame of invalid UTF-8 correctly (close 1007) but logs it with a
# traceback at ERROR level: a handled client error, not a server fault, so not counted.
HANDLED_UPSTREAM = "Invalid UTF-8 sequence received from client.\nTraceback"


def logged_tracebacks(log: str) -> int:
    """Tracebacks in a server log, less the client errors uvicorn handles but logs loudly."""
    return log.count("Traceback") - log.count(HANDLED_UPSTREAM)


class ServeProcess(ServerProcess):
    """``python -m seerl.cli serve BUNDLE`` on 127.0.0.1 with its log in ``log_dir``."""

    def __init__(self, bundle: Path | str, *args: str, log_dir: Path, **kwargs) -> None:
        super().__init__(bundle, *args, log_dir=log_dir, **kwargs)

    def log(self) -> str:
        return self.output()

    def alive(self) -> bool:
        """The process runs and answers /healthz."""
        if self.proc.poll() is not None:
            return False
        try:
            return httpx.get(f"{self.url}/healthz", timeout=5).status_code == 200
        except httpx.TransportError:
            return False

    def server_errors(self) -> int:
        """Answers with a 5xx other than the designed 503 (from /metrics), plus logged tracebacks."""
        text = httpx.get(f"{self.url}/metrics", timeout=5).text
        count = 0
        for line in text.splitlines():
            designed = 'status="503"' in line  # busy / draining, with Retry-After
            if line.startswith("seerl_errors_total{") and 'status="5' in line and not designed:
                count += int(float(line.rsplit(" ", 1)[1]))
        return count + logged_tracebacks(self.log())


# --- the load client ---------------------------------------------------------------------------


def http_request(
    method: str, path: str, body: bytes = b"", headers: dict[str, str] | None = None
) -> bytes:
    """One pre-encoded HTTP/1.1 keep-alive request."""
    lines = [f"{method} {path} HTTP/1.1", f"Host: {HOST}", f"Content-Length: {len(body)}"]
    lines += [f"{k}: {v}" for k, v in (headers or {}).items()]
    return ("\r\n".join(lines) + "\r\n\r\n").encode() + body


class Connection:
    """One keep-alive HTTP/1.1 connection: send a request, read one whole response."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.reader: asyncio.StreamReader | None = None
        self.writer: asyncio.StreamWriter | None = None

    async def open(self) -> None:
        self.reader, self.writer = await asyncio.open_connection(HOST, self.port)

    def send(self, raw: bytes) -> None:
        assert self.writer is not None
        self.writer.write(raw)  # synchronous: in the kernel's buffer once this returns

    async def receive(self) -> tuple[int, bytes]:
        assert self.reader is not None and self.writer is not None
        await self.writer.drain()
        head = await self.reader.readuntil(b"\r\n\r\n")
        status = int(head[9:12])
        length = 0
        for line in head.split(b"\r\n")[1:]:
            name, _, value = line.partition(b":")
            if name.strip().lower() == b"content-length":
                length = int(value)
        return status, await self.reader.readexactly(length)

    async def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            with contextlib.suppress(Exception):
                await self.writer.wait_closed()


@dataclass
class LoadReport:
    """What a load run saw: every request's outcome, latencies, and the server's RSS over time."""

    duration_s: float = 0.0
    connections: int = 0
    requests: int = 0
    failures: list[str] = field(default_factory=list)  # one line per failed request (first 50)
    failed: int = 0
    latencies_s: list[float] = field(default_factory=list)
    rss_kib: list[tuple[float, int]] = field(default_factory=list)  # (seconds since start, KiB)
    in_flight_at_stop: int = 0  # requests sent, not yet answered, when sending stopped
    pending: int = 0  # requests sent and not yet answered, now

    def fail(self, line: str) -> None:
        self.failed += 1
        if len(self.failures) < 50:
            self.failures.append(line)

    def percentile_ms(self, q: float) -> float:
        return float(np.percentile(self.latencies_s, q) * 1000) if self.latencies_s else 0.0

    @property
    def throughput(self) -> float:
        return self.requests / self.duration_s if self.duration_s else 0.0

    def rss_growth(self) -> float:
        """Relative growth of mean RSS from the first to the last quarter of the samples."""
        values = [kib for _, kib in self.rss_kib]
        if len(values) < 8:
            raise ValueError(f"too few RSS samples ({len(values)}) to compare quarters")
        q = len(values) // 4
        first, last = float(np.mean(values[:q])), float(np.mean(values[-q:]))
        return (last - first) / first

    def summary(self) -> dict:
        rss = [kib for _, kib in self.rss_kib]
        return {
            "duration_s": round(self.duration_s, 2),
            "connections": self.connections,
            "requests": self.requests,
            "answered": len(self.latencies_s),  # requests whose answer was read to its end
            "failed": self.failed,
            "throughput_rps": round(self.throughput, 1),
            "p50_ms": round(self.percentile_ms(50), 3),
            "p99_ms": round(self.percentile_ms(99), 3),
            "max_ms": round(max(self.latencies_s, default=0.0) * 1000, 3),
            "rss_first_mib": round(rss[0] / 1024, 1) if rss else None,
            "rss_last_mib": round(rss[-1] / 1024, 1) if rss else None,
            "rss_growth_pct": round(self.rss_growth() * 100, 2) if len(rss) >= 8 else None,
        }


# A request factory: (connection index, sequence number) -> (raw request, tag passed to check).
RequestFactory = Callable[[int, int], tuple[bytes, object]]
# A response check: (tag, sent, answered, status, body) -> None when fine, else why it failed.
ResponseCheck = Callable[[object, float, float, int, bytes], str | None]


async def drive(
    port: int,
    *,
    duration_s: float,
    connections: int,
    make_request: RequestFactory,
    check: ResponseCheck | None = None,
    rss_pid: int | None = None,
    rss_every_s: float = 0.2,
    stop: asyncio.Event | None = None,
    report: LoadReport | None = None,
) -> LoadReport:
    """Closed-loop load: ``connections`` keep-alive connections, each sending its next request as
    soon as the previous one is answered, until ``duration_s`` passes or ``stop`` is set.

    A request sent is always read to its end; a status other than 200, a connection error or a
    failed ``check`` is a failure. Time stamps are ``time.monotonic()``. Pass ``report`` to
    watch it live (``report.pending``).
    """
    report = report or LoadReport()
    report.connections = connections
    stop = stop or asyncio.Event()
    conns = [Connection(port) for _ in range(connections)]
    await asyncio.gather(*(c.open() for c in conns))
    start = time.monotonic()

    async def worker(k: int) -> None:
        conn, seq = conns[k], 0
        while not stop.is_set():
            raw, tag = make_request(k, seq)
            seq += 1
            sent = time.monotonic()
            try:
                conn.send(raw)
                report.pending += 1
                try:
                    status, body = await conn.receive()
                finally:
                    report.pending -= 1
            except (OSError, asyncio.IncompleteReadError, ValueError) as exc:
                report.requests += 1
                report.fail(f"conn {k} seq {seq}: {type(exc).__name__}: {exc}")
                return  # this connection is gone; the others carry on
            done = time.monotonic()
            report.requests += 1
            report.latencies_s.append(done - sent)
            if status != 200:
                report.fail(f"conn {k} seq {seq}: HTTP {status}: {body[:200]!r}")
            elif check is not None and (why := check(tag, sent, done, status, body)):
                report.fail(f"conn {k} seq {seq}: {why}")

    async def sample_rss() -> None:
        while not stop.is_set():
            with contextlib.suppress(OSError, RuntimeError):
                report.rss_kib.append((time.monotonic() - start, rss_kib(rss_pid)))
            await asyncio.sleep(rss_every_s)

    async def timer() -> None:
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), duration_s)
        if not stop.is_set():
            report.in_flight_at_stop = report.pending
        stop.set()

    tasks = [asyncio.create_task(worker(k)) for k in range(connections)]
    helpers = [asyncio.create_task(timer())]
    if rss_pid is not None:
        helpers.append(asyncio.create_task(sample_rss()))
    await asyncio.gather(*tasks)
    report.duration_s = time.monotonic() - start
    stop.set()
    await asyncio.gather(*helpers)
    await asyncio.gather(*(c.close() for c in conns))
    return report
