"""``seerl serve``: run the FastAPI app under uvicorn (docs/architecture.md).

Flags become ``SEERL_*`` environment variables, so every uvicorn worker builds the same app from
``server.app:create_app``. The bundle is loaded here first, exactly as the server will load it
(``server.runtime.load``), so a bundle that cannot serve is refused at once with one line,
"cannot serve BUNDLE: why", and exit status 2, instead of inside a worker.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from pydantic import ValidationError

from seerl.cli import CommandError
from server.settings import MiB, ServerSettings

_DEFAULTS = ServerSettings.model_fields


class ServeError(CommandError, ValueError):
    """A user error of ``seerl serve`` (also a ValueError, so ``python -m seerl.cli`` reports it)."""


def _default(name: str) -> object:
    return _DEFAULTS[name].default


def floor_arg(text: str) -> str:
    """``--auto-floor``: worst, none, or a finite number (kept as text for SEERL_AUTO_FLOOR)."""
    if text in ("worst", "none"):
        return text
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if value != value or value in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"expected worst, none or a finite number, got {text!r}")
    return text


def build_parser(command: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=f"seerl {command}",
        description="Serve a SEERL bundle over HTTP: POST /act (JSON or msgpack), WS /act/ws, "
        "GET /info, /healthz, /readyz, /metrics, /stats, POST /admin/reload, and a page of the "
        "ensemble at GET /. Every flag can also be set as SEERL_<NAME> in the environment "
        "(e.g. SEERL_TOKEN).",
    )
    parser.add_argument(
        "bundle",
        nargs="?",
        default=None,
        metavar="BUNDLE_DIR",
        help="bundle directory, or the name of a bundle shipped with the package (pendulum-sac, "
        "cartpole-a2c, hopper-sac); default: the embedded default bundle",
    )
    parser.add_argument("--host", default=None, help=f"interface (default {_default('host')})")
    parser.add_argument("--port", type=int, default=None, help=f"port (default {_default('port')})")
    parser.add_argument(
        "--strategy", default=None, help="default strategy (default: the bundle's default_strategy)"
    )
    parser.add_argument(
        "--members",
        choices=["selected", "all"],
        default=None,
        help="which members to load (default selected)",
    )
    parser.add_argument(
        "--token", default=None, help="bearer token of /admin/reload; without one it is off"
    )
    parser.add_argument(
        "--api-key", default=None, help="require this X-API-Key on /act, /act/ws and /info"
    )
    parser.add_argument("--workers", type=int, default=None, help="uvicorn worker processes (1)")
    parser.add_argument(
        "--max-body-bytes",
        type=int,
        default=None,
        help=f"largest request body, 413 beyond (default {4 * MiB})",
    )
    parser.add_argument(
        "--max-batch", type=int, default=None, help="most observations per request (1024)"
    )
    parser.add_argument(
        "--max-concurrency",
        type=int,
        default=None,
        help="requests in flight before 503 + Retry-After (64)",
    )
    parser.add_argument(
        "--batching",
        choices=["on", "off"],
        default=None,
        help="micro-batch concurrent requests into one forward (on)",
    )
    parser.add_argument(
        "--batch-window-ms", type=float, default=None, help="micro-batch wait window (1.0)"
    )
    parser.add_argument(
        "--backend",
        choices=["auto", "torch", "onnx"],
        default=None,
        help="what runs the fused forward: torch, or ONNX Runtime (extra 'onnx', faster on CPU); "
        "auto: onnx when the extra is installed; strategies stay per request (default auto)",
    )
    parser.add_argument(
        "--torch-threads", type=int, default=None, help="torch (or ONNX Runtime) threads (1)"
    )
    parser.add_argument(
        "--no-access-log", action="store_true", help="turn uvicorn's access log off"
    )
    parser.add_argument("--log-level", default=None, help="uvicorn log level (info)")
    parser.add_argument(
        "--default",
        choices=["decision", "auto"],
        default=None,
        help="what a request naming neither strategy nor members gets: the decision's winner, or "
        "auto (per episode, the candidate a conservative bandit assigns, learning from reported "
        "returns; needs --feedback-token, and loads every member unless --members is given) "
        "(default decision)",
    )
    parser.add_argument(
        "--feedback-token",
        default=None,
        help="bearer token of POST /episodes/{id}, the reported returns (distinct from --token); "
        "without one strategy auto is off",
    )
    parser.add_argument(
        "--auto-state",
        default=None,
        help="directory of auto's episode log, SQLite (default $XDG_STATE_HOME/seerl, "
        "~/.local/state/seerl)",
    )
    parser.add_argument(
        "--auto-alpha",
        type=float,
        default=None,
        help="auto keeps its cumulative return >= (1 - alpha) x the decision's winner's (0.05)",
    )
    parser.add_argument(
        "--auto-floor",
        type=floor_arg,
        default=None,
        metavar="worst|none|RETURN",
        help="the return auto's budget counts as earning nothing: alpha x the winner's lead "
        "over it may be spent exploring. worst: the lowest mean the decision measured "
        "(default); none: 0; or a number",
    )
    parser.add_argument(
        "--auto-rank-by",
        choices=["mean", "cvar10"],
        default=None,
        help="auto ranks candidates by the mean return or by the mean of the worst 10%% of "
        "episodes (mean)",
    )
    parser.add_argument(
        "--ray",
        action="store_true",
        help="run as a Ray Serve deployment (extra 'ray'; docs/ray.md); --host/--port are Serve's",
    )
    parser.add_argument(
        "--replicas", type=int, default=None, help="Ray Serve replicas, each loads the bundle (2)"
    )
    parser.add_argument(
        "--address",
        default=None,
        help="Ray cluster to join (e.g. auto, HOST:6379, ray://HOST:10001); default: start a "
        "local Ray",
    )
    parser.add_argument(
        "--replica-cpus", type=float, default=None, help="logical CPUs per Ray replica (1)"
    )
    return parser


def settings_message(exc: ValidationError) -> str:
    """The settings' refusal as one line per field (flags and SEERL_* variables alike)."""
    parts = []
    for err in exc.errors(include_url=False):
        where = ".".join(str(p) for p in err.get("loc", ()))
        message = str(err.get("msg", "invalid")).removeprefix("Value error, ")
        parts.append(f"{where}: {message}" if where else message)
    return "; ".join(parts)


def _environment(args: argparse.Namespace) -> dict[str, str]:
    """The SEERL_* variables the flags set (only the ones given)."""
    values: dict[str, object | None] = {
        "bundle": args.bundle,
        "host": args.host,
        "port": args.port,
        "strategy": args.strategy,
        "members": args.members,
        "token": args.token,
        "api_key": args.api_key,
        "workers": args.workers,
        "max_body_bytes": args.max_body_bytes,
        "max_batch": args.max_batch,
        "max_concurrency": args.max_concurrency,
        "batching": None if args.batching is None else args.batching == "on",
        "batch_window_ms": args.batch_window_ms,
        "backend": args.backend,
        "torch_threads": args.torch_threads,
        "access_log": False if args.no_access_log else None,
        "log_level": args.log_level,
        "default_answer": args.default,
        "feedback_token": args.feedback_token,
        "auto_state": args.auto_state,
        "auto_alpha": args.auto_alpha,
        "auto_rank_by": args.auto_rank_by,
        "auto_floor": args.auto_floor,
    }
    if args.default == "auto" and args.members is None:  # the candidates span every member
        values["members"] = "all"
    return {f"SEERL_{k.upper()}": str(v) for k, v in values.items() if v is not None}


def _check_ray_flags(args: argparse.Namespace) -> None:
    ray_only = [
        flag
        for flag, value in (
            ("--replicas", args.replicas),
            ("--address", args.address),
            ("--replica-cpus", args.replica_cpus),
        )
        if value is not None
    ]
    if not args.ray:
        if ray_only:
            raise ServeError(f"{', '.join(ray_only)} only apply with --ray")
        return
    if args.workers is not None:
        raise ServeError("--workers is uvicorn's; with --ray use --replicas N")
    if args.token is not None or os.environ.get("SEERL_TOKEN"):
        raise ServeError(
            "--ray serves without /admin/reload (a reload would reach one replica); "
            "redeploy with the new bundle instead (docs/ray.md)"
        )
    try:
        import ray  # noqa: F401
        from ray import serve  # noqa: F401
    except ImportError:
        raise ServeError("--ray needs Ray Serve: pip install 'seerl[ray]' (ray[serve])") from None


def _serve_on_ray(
    args: argparse.Namespace, settings: ServerSettings, bundle: Path, bundle_id: str
) -> int:
    from server.ray_serve import RayOptions, serve_forever

    options = RayOptions(
        replicas=2 if args.replicas is None else args.replicas,
        address=args.address,
        replica_cpus=1.0 if args.replica_cpus is None else args.replica_cpus,
        max_ongoing_requests=settings.max_concurrency,
    )
    if options.replicas < 1 or options.replica_cpus <= 0:
        raise ServeError("--replicas must be >= 1 and --replica-cpus > 0")
    environment = {k: v for k, v in os.environ.items() if k.startswith("SEERL_")}
    return serve_forever(
        environment,
        bundle,
        bundle_id,
        host=settings.host,
        port=settings.port,
        options=options,
        access_log=settings.access_log,
        log_level=settings.log_level,
    )


def run(command: str, args: argparse.Namespace) -> int:
    _check_ray_flags(args)
    import torch

    from seerl.bundle import BundleError, bundle_dir_of
    from server.auto import decision_table
    from server.errors import ApiError
    from server.runtime import load, resolve_bundle_path
    from server.uvicorn_runner import run_uvicorn

    os.environ.update(_environment(args))
    try:
        settings = ServerSettings()
    except ValidationError as exc:
        raise ServeError(settings_message(exc)) from None
    if settings.backend == "onnx":
        import importlib.util

        from server.runtime import ONNX_MODULES

        missing = [m for m in ONNX_MODULES if importlib.util.find_spec(m) is None]
        if missing:
            raise ServeError(
                f"--backend onnx needs the 'onnx' extra ({', '.join(missing)} missing): "
                "pip install 'seerl[onnx]'"
            )
    try:
        bundle = resolve_bundle_path(settings.bundle)
    except FileNotFoundError as exc:
        raise ServeError(f"no BUNDLE_DIR given and {exc}") from None
    if not bundle.exists():
        raise ServeError(f"BUNDLE_DIR {bundle} does not exist")
    try:
        bundle, note = bundle_dir_of(bundle)
        if note:
            print(f"seerl {command}: {note}", file=sys.stderr)
        # The whole load the server will do (server.runtime.load, which the lifespan and
        # /admin/reload use too): a bundle that cannot serve is refused here, in one line. With
        # the server's torch threads: the warm-up forward would start a pool of its own otherwise.
        torch.set_num_threads(settings.torch_threads)
        loaded = load(bundle, settings.members, settings.strategy)
        bundle_id = loaded.id
        if settings.default_answer == "auto":
            decision_table(loaded)  # a bundle without a decision table cannot serve auto
    except ApiError as exc:
        raise ServeError(f"cannot serve {bundle} with --default auto: {exc.detail}") from None
    except BundleError as exc:
        raise ServeError(f"cannot serve {bundle}: {exc}") from None
    os.environ["SEERL_BUNDLE"] = str(bundle.resolve())
    if args.ray:
        return _serve_on_ray(args, settings, bundle, bundle_id)
    run_uvicorn(settings)
    return 0
