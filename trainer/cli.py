"""``seerl train`` (DESIGN §8): train with Eq. 1, snapshot every cycle, select, write the bundle."""

from __future__ import annotations

import argparse
import contextlib
import errno
import shlex
import shutil
from collections.abc import Iterator
from pathlib import Path

import tomllib

from seerl.cli import CommandError
from trainer.config import BASELINES, coerce_value
from trainer.learners import ALGOS
from trainer.presets import set_nested

SELECTORS = ("qp", "top-return", "last-m", "all", "random")


class _DefaultsFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Show "(default: X)" unless the help already says its default or the default is None."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        # Identity, not ==: a default of 0 (--seed) is worth showing, unlike None/False/[].
        if (
            "default" in text
            or action.default is None
            or action.default is False
            or action.default == []
        ):
            return text
        return super()._get_help_string(action)


def build_parser(command: str = "train") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=f"seerl {command}",
        usage=(
            f"seerl {command} ENV_ID --algo ALGO --timesteps T --out RUN_DIR [options]\n"
            f"       seerl {command} --resume RUN_DIR"
        ),
        description=(
            "Train one agent with the cyclic cosine learning rate of Eq. 1, save a snapshot at the "
            "end of every cycle, select m members and write RUN_DIR/bundle."
        ),
        formatter_class=_DefaultsFormatter,
        epilog=(
            "Hyperparameters come from RL Zoo presets per algorithm and env family (classic, "
            "mujoco, atari; trainer/presets.py), then --config, then --set. Default alpha_0 "
            "without a preset: "
            + ", ".join(f"{name} {spec.lr_max:g}" for name, spec in sorted(ALGOS.items()))
            + "."
        ),
    )
    parser.add_argument(
        "env_id",
        nargs="?",
        metavar="ENV_ID",
        help="gymnasium env id, e.g. CartPole-v1, HalfCheetah-v5, ALE/Pong-v5, PongNoFrameskip-v4 "
        "(required unless --resume)",
    )
    parser.add_argument(
        "--algo", choices=sorted(ALGOS), help="base learner (required unless --resume)"
    )
    parser.add_argument(
        "--timesteps",
        type=int,
        metavar="T",
        help="T, env steps of the whole run (required unless --resume)",
    )
    parser.add_argument("--cycles", type=int, default=5, help="M, cycles = snapshots")
    parser.add_argument(
        "--lr-max", type=float, default=None, help="alpha_0 of Eq. 1 (default: the preset's rate)"
    )
    parser.add_argument(
        "--members",
        type=int,
        default=None,
        help="m, members the selection keeps (default: 3, at most --cycles)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of learner, envs and reservoir")
    parser.add_argument(
        "--n-envs", type=int, default=None, help="parallel envs (default: the preset's)"
    )
    parser.add_argument(
        "--baseline",
        choices=BASELINES,
        default="none",
        help="B1 = independent runs, B3 = random gradient perturbation",
    )
    parser.add_argument(
        "--selector", choices=SELECTORS, default="qp", help="policy selection at the end"
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="RUN_DIR",
        help="run directory to write (required unless --resume)",
    )
    parser.add_argument(
        "--resume",
        type=Path,
        default=None,
        metavar="RUN_DIR",
        help="continue an interrupted run from its last snapshot",
    )
    parser.add_argument("--force", action="store_true", help="replace a non-empty --out directory")
    parser.add_argument("--tensorboard", action="store_true", help="also log to RUN_DIR/tb")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument(
        "--torch-threads",
        type=int,
        default=1,
        help="torch CPU threads (default 1: small nets train faster on one thread per process)",
    )
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE.toml",
        help="TOML file of preset overrides (keys as for --set; tables nest)",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a preset entry, e.g. n_steps=16 or policy_kwargs.net_arch=[64,64]",
    )
    return parser


def parse_settings(config_file: Path | None, assignments: list[str]) -> dict:
    """--config FILE.toml then --set KEY=VALUE pairs (later wins) as one nested dict."""
    settings: dict = {}
    if config_file is not None:
        if not config_file.is_file():
            raise FileNotFoundError(f"--config {config_file}: no such file")
        try:
            settings = tomllib.loads(config_file.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"--config {config_file}: not valid TOML ({exc})") from exc
    for item in assignments:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set expects KEY=VALUE, got {item!r}")
        set_nested(settings, key.strip(), coerce_value(value.strip()))
    return settings


def _check_out(out: Path, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise ValueError(
            f"--out {out} is not empty; pass --resume {out} to continue it or --force to replace it"
        )


@contextlib.contextmanager
def _disk_full_is_a_user_error(run_dir: Path) -> Iterator[None]:
    """A full disk (or quota) ends ``seerl train`` with one line that says what to do, not a
    traceback; snapshots are written atomically, so the complete ones stay resumable."""
    try:
        yield
    except OSError as exc:
        if exc.errno not in (errno.ENOSPC, errno.EDQUOT):
            raise
        raise CommandError(
            f"no space left on device while writing {exc.filename or run_dir}: free some space, "
            f"then continue with --resume {run_dir} (complete snapshots are kept)"
        ) from None


@contextlib.contextmanager
def _interrupt_says_how_to_resume(run_dir: Path) -> Iterator[None]:
    """Ctrl-C ends ``seerl train`` with the command that continues the run (exit status 130);
    snapshots are written atomically, so every complete one is kept."""
    try:
        yield
    except KeyboardInterrupt:
        from trainer.run import list_snapshots

        done = len(list_snapshots(run_dir)) if run_dir.is_dir() else 0
        kept = f"{done} snapshot{'' if done == 1 else 's'} kept"
        raise KeyboardInterrupt(
            f"{kept}; continue with: seerl train --resume {shlex.quote(str(run_dir))}"
        ) from None


def run(command: str, args: argparse.Namespace) -> int:
    import torch

    from seerl.bundle import read_manifest
    from seerl.selection_table import format_selection_table
    from trainer.run import load_config
    from trainer.select_run import select_and_export
    from trainer.train import resolve_config, train

    if args.resume is not None:
        run_dir = Path(args.resume)
        config = load_config(run_dir)
        config.progress_bar = not args.no_progress
        members = config.members
    else:
        missing = [
            f
            for f, v in (
                ("ENV_ID", args.env_id),
                ("--algo", args.algo),
                ("--timesteps", args.timesteps),
                ("--out", args.out),
            )
            if v is None
        ]
        if missing:
            raise ValueError(f"missing {', '.join(missing)} (or pass --resume RUN_DIR)")
        run_dir = Path(args.out)
        _check_out(run_dir, args.force)
        config = resolve_config(
            args.env_id,
            args.algo,
            args.timesteps,
            cycles=args.cycles,
            lr_max=args.lr_max,
            members=args.members if args.members is not None else min(3, args.cycles),
            seed=args.seed,
            n_envs=args.n_envs,
            baseline=args.baseline,
            selector=args.selector,
            settings=parse_settings(args.config, args.set),
            tensorboard=args.tensorboard,
            progress_bar=not args.no_progress,
        )
        members = config.members
        if run_dir.exists() and args.force:
            shutil.rmtree(run_dir)
    torch.set_num_threads(args.torch_threads)
    with _disk_full_is_a_user_error(run_dir), _interrupt_says_how_to_resume(run_dir):
        train(config, run_dir, resume=args.resume is not None)
        bundle = select_and_export(
            run_dir,
            members=members,
            selector=config.selector,
            beta=1.0,
            out_dir=run_dir / "bundle",
            progress=config.progress_bar,
        )
    print(format_selection_table(read_manifest(bundle)))
    print(f"run: {run_dir}\nbundle: {bundle}")
    return 0
