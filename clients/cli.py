"""``seerl evaluate`` and ``seerl report`` (docs/architecture.md); ``seerl.cli`` imports this lazily."""

from __future__ import annotations

import argparse
import sys

from seerl.cli import CommandError, HelpFormatter


def _int_list(text: str) -> list[int]:
    try:
        values = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated member indices, got {text!r}"
        ) from None
    if not values:
        raise argparse.ArgumentTypeError("expected at least one member index")
    return values


def _evaluate_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="seerl evaluate",
        description="Step the bundle's env against a server or a bundle: N episodes per strategy on "
        "the same seeds, plus each single member and the last snapshot alone as references.",
        formatter_class=HelpFormatter,
    )
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument(
        "--server", metavar="URL", help="a running `seerl serve`, e.g. http://127.0.0.1:8000"
    )
    source.add_argument(
        "--bundle", metavar="DIR", help="a bundle directory, run in-process (no server)"
    )
    p.add_argument(
        "--env",
        metavar="ENV_ID",
        default=None,
        help="env id instead of the bundle's (its wrappers are kept)",
    )
    p.add_argument("--episodes", type=int, required=True, help="episodes per strategy")
    p.add_argument(
        "--strategies", default="all", help="'all' (those fitting the action space) or a comma list"
    )
    p.add_argument(
        "--members",
        type=_int_list,
        default=None,
        help="members to aggregate (comma list); default all loaded",
    )
    p.add_argument("--seed", type=int, default=0, help="episode i starts from env seed SEED + i")
    p.add_argument(
        "--n-envs", type=int, default=1, help="envs stepped side by side (subprocesses when > 1)"
    )
    p.add_argument(
        "--max-episode-steps", type=int, default=None, help="cut episodes at this many steps"
    )
    p.add_argument(
        "--no-references", action="store_true", help="skip the single-member and last-snapshot rows"
    )
    p.add_argument(
        "--codec",
        choices=("json", "msgpack"),
        default="msgpack",
        help="request encoding (--server)",
    )
    p.add_argument(
        "--transport", choices=("ws", "http"), default="ws",
        help="--server: one WebSocket for the whole run (faster), or one POST /act per step",
    )  # fmt: skip
    p.add_argument("--timeout", type=float, default=30.0, help="seconds per request (--server)")
    p.add_argument(
        "--bundle-members", choices=("selected", "all"), default="selected",
        help="members loaded from --bundle, as `seerl serve --members`",
    )  # fmt: skip
    p.add_argument(
        "--json", metavar="PATH", default=None, help="write the results as JSON (atomically)"
    )
    p.add_argument(
        "--plot", metavar="PATH", default=None, help="write a bar plot (PNG) of the returns"
    )
    p.add_argument(
        "--video", metavar="DIR", default=None,
        help="also record one episode per strategy (env seed SEED) as DIR/STRATEGY-episode-0.mp4 "
        "(replacing a video of that name)",
    )  # fmt: skip
    p.add_argument(
        "--video-steps", type=int, default=3_000,
        help="most env steps per video (frames stay in memory until the file is written)",
    )  # fmt: skip
    p.add_argument(
        "--report-returns", action="store_true",
        help="--server: play the server's strategy auto instead, one POST /act per step with "
        "an episode id, and report each episode's return (docs/auto.md); the table is per "
        "candidate the server assigned. --n-envs episodes run side by side",
    )  # fmt: skip
    p.add_argument(
        "--feedback-token", default=None,
        help="the server's feedback token for --report-returns (default $SEERL_FEEDBACK_TOKEN)",
    )  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


def _run_reported(args: argparse.Namespace) -> int:
    from clients.client import SeerlClient
    from clients.feedback import format_reported, play_reported
    from seerl.atomic import write_json_atomic

    if not args.server:
        raise ValueError("--report-returns reports to a server: give --server URL")
    if args.episodes < 1:
        raise ValueError(f"--episodes must be at least 1, got {args.episodes}")
    with SeerlClient(
        args.server, codec=args.codec, timeout=args.timeout, feedback_token=args.feedback_token
    ) as client:
        if client.feedback_token is None:
            raise ValueError(
                "--report-returns needs the server's feedback token: --feedback-token or "
                "SEERL_FEEDBACK_TOKEN"
            )
        document = play_reported(
            client, episodes=args.episodes, seed=args.seed, n_envs=args.n_envs,
            env_id=args.env, max_episode_steps=args.max_episode_steps,
        )  # fmt: skip
    print(format_reported(document))
    if args.json:
        print(f"wrote {write_json_atomic(args.json, document)}")
    return 0


def _report_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="seerl report",
        description="PNG plots of a run (LR schedule, training curve, KL heatmap, selection "
        "weights, evaluation bars) and a report.md linking them.",
        formatter_class=HelpFormatter,
    )
    p.add_argument("run_dir", metavar="RUN_DIR", help="a `seerl train` run directory")
    p.add_argument(
        "--out", metavar="DIR", default=None, help="output directory (default RUN_DIR/report)"
    )
    p.add_argument(
        "--eval", metavar="PATH", default=None,
        help="an evaluation JSON of `seerl evaluate` (default RUN_DIR/eval.json when present)",
    )  # fmt: skip
    return p


def build_parser(command: str) -> argparse.ArgumentParser:
    if command == "evaluate":
        return _evaluate_parser()
    if command == "report":
        return _report_parser()
    raise ValueError(f"clients.cli has no command {command!r}")


def run(command: str, args: argparse.Namespace) -> int:
    from clients.client import SeerlError

    try:
        if command == "evaluate":
            return _run_evaluate(args)
        if command == "report":
            return _run_report(args)
    except SeerlError as exc:
        raise CommandError(str(exc)) from exc
    raise ValueError(f"clients.cli has no command {command!r}")


def _run_evaluate(args: argparse.Namespace) -> int:
    from clients.evaluate import EvalConfig, evaluate, format_table
    from seerl.atomic import write_json_atomic

    if args.report_returns:
        return _run_reported(args)

    if args.video is not None:
        from clients.video import check_video_support, prepare_headless_rendering

        prepare_headless_rendering()  # before any env imports MuJoCo or pygame
        check_video_support()
        if args.video_steps < 1:
            raise ValueError(f"--video-steps must be at least 1, got {args.video_steps}")
    strategies = (
        "all"
        if args.strategies == "all"
        else [s.strip() for s in args.strategies.split(",") if s.strip()]
    )
    config = EvalConfig(
        episodes=args.episodes,
        strategies=strategies,
        members=args.members,
        seed=args.seed,
        n_envs=args.n_envs,
        env_id=args.env,
        max_episode_steps=args.max_episode_steps,
        references=not args.no_references,
        progress=not args.quiet and sys.stderr.isatty(),
    )
    if config.episodes < 1:  # before connecting or loading anything
        raise ValueError(f"--episodes must be at least 1, got {config.episodes}")

    def run(backend, source: dict) -> dict:
        document = evaluate(backend, config, source=source)
        if args.video is not None:
            from clients.video import record_videos

            document["videos"] = record_videos(
                backend, config, args.video, max_steps=args.video_steps
            )
        return document

    if args.server:
        from clients.client import SeerlClient

        source = {"server": args.server, "codec": args.codec, "transport": args.transport}
        with SeerlClient(args.server, codec=args.codec, timeout=args.timeout) as client:
            client.info()  # fail fast (with retries) before opening a WebSocket
            if args.transport == "ws":
                with client.session() as session:
                    document = run(session, source)
            else:
                document = run(client, source)
    else:
        from clients.local import LocalEnsemble
        from seerl.bundle import bundle_dir_of

        bundle, note = bundle_dir_of(args.bundle)
        if note:
            print(f"seerl evaluate: {note}", file=sys.stderr)
        backend = LocalEnsemble(bundle, members=args.bundle_members)
        document = run(backend, {"bundle": str(bundle)})
    print(format_table(document))
    for video in document.get("videos", []):
        print(
            f"wrote {video['path']} ({video['name']}: return {video['return']:.2f} "
            f"in {video['steps']} steps)"
        )
    if args.json:
        print(f"wrote {write_json_atomic(args.json, document)}")
    if args.plot:
        from clients.plots import plot_evaluation

        print(f"wrote {plot_evaluation(document, args.plot)}")
    return 0


def _run_report(args: argparse.Namespace) -> int:
    from pathlib import Path

    from clients.report import write_report

    out = args.out or Path(args.run_dir) / "report"
    result = write_report(args.run_dir, out, eval_path=args.eval)
    for path in result.plots.values():
        print(f"wrote {path}")
    for name, why in result.skipped.items():
        print(f"skipped {name}: {why}")
    print(f"wrote {result.markdown}")
    return 0
