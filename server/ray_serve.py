"""``seerl serve --ray``: the same FastAPI app as a Ray Serve deployment (docs/ray.md).

Each replica is a Ray actor that builds the app with :func:`server.app.create_app` from the same
``SEERL_*`` variables a uvicorn worker reads (they travel as the deployment's constructor
argument, so the admin token is not shown in the dashboard's runtime environment). Ray Serve
(2.61) runs the app's lifespan in the replica, so every replica verifies and loads the bundle once
and drains on shutdown exactly as the single-process server does; the routes, codecs, limits and
the project's micro-batcher are the same code. Ray Serve's HTTP proxy (one per node) listens on
``host:port`` and spreads requests over the replicas.

Differences from ``seerl serve`` that a client can see: ``/metrics`` is the metrics of whichever
replica answered (Ray's own per-replica metrics are on the Ray metrics port); ``/admin/reload``
is off (a reload would reach one replica: redeploy instead, see docs/ray.md).
"""

from __future__ import annotations

import logging
import os
import signal
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import ray
from ray import serve

from seerl.bundle import bundle_identity, verify_bundle
from server.app import create_app

if TYPE_CHECKING:
    from fastapi import FastAPI

log = logging.getLogger("seerl.server")

APP_NAME = "seerl"  # the Serve application name; `serve status` shows it


@serve.deployment(name="SeerlServer", health_check_period_s=5, graceful_shutdown_timeout_s=35)
@serve.ingress(create_app)  # a builder: evaluated in each replica, after __init__ set the env
class SeerlServer:
    """One replica: the FastAPI app of ``create_app()`` over the environment it is given."""

    app: FastAPI  # set by serve.ingress

    def __init__(self, environment: dict[str, str], bundle_id: str) -> None:
        # A replica is its own process: setting its environment is what a uvicorn worker inherits.
        os.environ.update(environment)
        self.bundle_id = bundle_id
        # This node's copy of the bundle path must be the bundle the deploying command verified
        # (shared storage or a per-node copy): refuse to start otherwise. The lifespan then
        # verifies it again as it loads it, as on a single server.
        path = environment.get("SEERL_BUNDLE")
        if path:
            found = bundle_identity(verify_bundle(path))
            if found != bundle_id:
                raise RuntimeError(f"{path} on this node is bundle {found}, expected {bundle_id}")

    def check_health(self) -> None:
        """Ray Serve calls this periodically; raising restarts the replica."""
        loaded = self.app.state.seerl.runtime.current
        if loaded is None:
            raise RuntimeError("no bundle loaded")
        if loaded.id != self.bundle_id:  # a node with a different copy of the bundle path
            raise RuntimeError(f"replica serves bundle {loaded.id}, expected {self.bundle_id}")


@dataclass(frozen=True)
class RayOptions:
    """How ``seerl serve --ray`` deploys (the server settings themselves are SEERL_* variables)."""

    replicas: int = 2  # Serve replicas, each one process with its own copy of the ensemble
    address: str | None = None  # an existing cluster ("auto", "ray://host:10001", "host:6379")
    replica_cpus: float = 1.0  # logical CPUs a replica reserves (Ray schedules on these)
    max_ongoing_requests: int = 64  # per replica; above it the proxy queues


def application(
    environment: dict[str, str], bundle_id: str, options: RayOptions
) -> serve.Application:
    """The bound Serve application: ``options.replicas`` replicas of :class:`SeerlServer`."""
    if options.replicas < 1:
        raise ValueError(f"--replicas must be >= 1, got {options.replicas}")
    # serve.deployment made the class a Deployment; mypy does not apply class decorators
    return SeerlServer.options(  # type: ignore[attr-defined]
        num_replicas=options.replicas,
        max_ongoing_requests=options.max_ongoing_requests,
        ray_actor_options={"num_cpus": options.replica_cpus},
    ).bind(environment, bundle_id)


def connect(options: RayOptions) -> bool:
    """Join ``options.address`` or start a local Ray; returns True when it started a local one."""
    if ray.is_initialized():
        return False
    if options.address:
        ray.init(address=options.address, logging_level=logging.WARNING)
        return False
    # Logical CPUs: enough for every replica even on a small machine (they share the cores).
    cpus = max(os.cpu_count() or 1, int(options.replicas * options.replica_cpus + 0.999))
    ray.init(num_cpus=cpus, include_dashboard=False, logging_level=logging.WARNING)
    return True


def serve_forever(
    environment: dict[str, str],
    bundle: Path,
    bundle_id: str,
    *,
    host: str,
    port: int,
    options: RayOptions,
    access_log: bool = True,
    log_level: str = "warning",
) -> int:
    """Deploy, print where it listens, block until SIGINT/SIGTERM, then take the app down."""
    stop = threading.Event()
    local = connect(options)
    # After ray.init, which installs its own fatal-signal handler for SIGTERM in the driver.
    previous = {
        sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        logging_config = {"log_level": log_level.upper(), "enable_access_log": access_log}
        serve.start(http_options={"host": host, "port": port}, logging_config=logging_config)
        serve.run(
            application(environment, bundle_id, options),
            name=APP_NAME,
            route_prefix="/",
            logging_config=logging_config,
        )
        print(
            f"serving bundle {bundle_id} ({bundle}) on http://{host}:{port} with "
            f"{options.replicas} Ray Serve replicas; Ctrl-C to stop",
            flush=True,
        )
        while not stop.wait(1.0):
            pass
        print("stopping: draining replicas ...", flush=True)
    finally:
        try:
            if local:
                serve.shutdown()  # our own cluster: everything goes
            else:
                serve.delete(APP_NAME)  # a shared cluster: only our application
        finally:
            ray.shutdown()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    return 0


def build(args: dict[str, str]) -> serve.Application:
    """Application builder for Ray Serve's own tools (``serve run`` / ``serve deploy`` configs).

    ``args``: ``bundle`` (a path every node can read; default the embedded bundle), ``replicas``
    (default 2), ``replica_cpus`` (1) and any other server setting by its field name (``strategy``,
    ``members``, ``max_batch``, ...), as in ``serve run server.ray_serve:build bundle=/b``. A Serve
    config's ``autoscaling_config`` replaces ``replicas``.
    """
    from server.runtime import resolve_bundle_path
    from server.settings import ServerSettings

    args = dict(args)
    replicas = int(args.pop("replicas", 2))
    replica_cpus = float(args.pop("replica_cpus", 1.0))
    bundle = resolve_bundle_path(args.pop("bundle", None)).resolve()
    if "token" in args:
        raise ValueError("Ray Serve deployments have no /admin/reload; redeploy instead")
    manifest = verify_bundle(bundle)
    environment = {f"SEERL_{k.upper()}": str(v) for k, v in args.items()}
    environment["SEERL_BUNDLE"] = str(bundle)
    strings: dict[str, Any] = args  # pydantic converts and validates each value
    settings = ServerSettings(**strings)  # a bad value fails here, before any replica starts
    options = RayOptions(
        replicas=replicas,
        replica_cpus=replica_cpus,
        max_ongoing_requests=settings.max_concurrency,
    )
    return application(environment, bundle_identity(manifest), options)
