"""``seerl train``: train with Eq. 1, snapshot every cycle, select, write the bundle; and
``seerl presets``: the settings such a run resolves to, each with its source, as JSON."""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import shlex
import shutil
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import tomllib

from seerl.cli import CommandError, HelpFormatter
from trainer.cli.flags import add_episode_arguments, add_selection_arguments
from trainer.config import SEERL, coerce_value
from trainer.learners.registry import LEARNERS
from trainer.presets.resolve import Layer, set_nested
from trainer.selection.indicator import check_epsilon
from trainer.training.baselines import BASELINES, get_baseline, trained

PRESETS_EPILOG = (
    "Sources, later ones winning: project defaults; RL Zoo's tuned entry of ENV_ID "
    "(rl_zoo3/hyperparams/ALGO.yml of the installed rl-zoo3; another version's entry when the zoo "
    "lists only that, the generic 'atari' entry for Atari envs) or, for Rainbow/ACER/ACKTR and "
    "envs the zoo lacks, the project's preset per env family (trainer/presets/family.py); then "
    "--config, then --set. RL Zoo keys the trainer cannot honour are refused with a message; "
    'informational ones are listed with "ignored" and the reason. See docs/presets.md.'
)


def _add_settings_arguments(parser: argparse.ArgumentParser) -> None:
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


def build_presets_parser(command: str = "presets") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=f"seerl {command}",
        description=(
            "Print the hyperparameters `seerl train ENV_ID --algo ALGO` would use, as JSON: "
            '{"key": {"value": ..., "source": ...}}.'
        ),
        formatter_class=HelpFormatter,
        epilog=PRESETS_EPILOG,
    )
    parser.add_argument("env_id", metavar="ENV_ID", help="gymnasium env id, e.g. LunarLander-v3")
    parser.add_argument("--algo", choices=sorted(LEARNERS), required=True, help="base learner")
    _add_settings_arguments(parser)
    return parser


def build_parser(command: str = "train") -> argparse.ArgumentParser:
    if command == "presets":
        return build_presets_parser(command)
    parser = argparse.ArgumentParser(
        prog=f"seerl {command}",
        usage=(
            f"seerl {command} ENV_ID --algo ALGO --timesteps T --out RUN_DIR [options]\n"
            f"       seerl {command} --resume RUN_DIR"
        ),
        description=(
            "Train one agent with the cyclic cosine learning rate of Eq. 1, save a snapshot at the "
            "end of every cycle, select m members and write RUN_DIR/bundle. --baseline trains "
            "the paper's baselines instead, with the same budget T and M snapshots."
        ),
        formatter_class=HelpFormatter,
        epilog=(
            PRESETS_EPILOG
            + " `seerl presets ENV_ID --algo ALGO` prints them; the run logs them and keeps them "
            "in RUN_DIR/config.json. A zoo schedule lin_A gives alpha_0 = A for SEERL; plain and "
            "B1 runs keep the schedule. Default alpha_0 without a preset: "
            + ", ".join(f"{name} {spec.alpha0:g}" for name, spec in sorted(LEARNERS.items()))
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
        "--algo",
        choices=sorted(LEARNERS),
        help="base learner (required unless --resume or --baseline mixed)",
    )
    parser.add_argument(
        "--timesteps",
        type=int,
        metavar="T",
        help="T, env steps of the whole run (required unless --resume)",
    )
    parser.add_argument(
        "--algos",
        default=None,
        metavar="ALGO:COUNT,...",
        help="--baseline mixed (B2) only: the learners and how many members of each, e.g. "
        "a2c:2,acer:2,acktr:1 (T is split evenly over the members; settings of one learner: "
        "--set ALGO.KEY=VALUE)",
    )
    parser.add_argument(
        "--cycles",
        type=int,
        default=None,
        help="M, cycles = snapshots; with --baseline mixed, the members of --algos (default: 5)",
    )
    parser.add_argument(
        "--alpha0",
        type=float,
        default=None,
        help="alpha_0 of Eq. 1, and the constant rate of B1 and B3 (default: the preset's rate)",
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=0,
        help="run seed (>= 0) of learner, envs and reservoir; B1 derives its members' from it",
    )
    parser.add_argument(
        "--n-envs", type=int, default=None, help="parallel envs (default: the preset's)"
    )
    parser.add_argument(
        "--baseline",
        choices=trained(),
        default=SEERL,
        help="; ".join(f"{name} = {BASELINES[name].summary}" for name in trained()),
    )
    add_selection_arguments(
        parser,
        members_default="3, at most --cycles",
        selector_default="eval-return",
        selector_default_help="eval-return",
        strategy_and_beta=False,
    )
    add_episode_arguments(parser)
    parser.add_argument(
        "--epsilon",
        type=float,
        default=0.01,
        help="match radius of Eq. 4 for the selection at the end: ||a_i - a_e|| < EPSILON on "
        "actions rescaled to [-1, 1] per dimension (kept in the run's config)",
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
    _add_settings_arguments(parser)
    return parser


def parse_setting_layers(config_file: Path | None, assignments: list[str]) -> list[Layer]:
    """--config FILE.toml and --set KEY=VALUE pairs as source-labelled layers (later wins)."""
    layers: list[Layer] = []
    if config_file is not None:
        if not config_file.is_file():
            raise FileNotFoundError(f"--config {config_file}: no such file")
        try:
            layers.append((f"--config {config_file}", tomllib.loads(config_file.read_text())))
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"--config {config_file}: not valid TOML ({exc})") from exc
    assigned: dict = {}
    for item in assignments:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set expects KEY=VALUE, got {item!r}")
        set_nested(assigned, key.strip(), coerce_value(value.strip()))
    if assigned:
        layers.append(("--set", assigned))
    return layers


def run_presets(args: argparse.Namespace) -> int:
    """``seerl presets``: the resolved table on stdout (a zoo entry of another version, or none,
    is logged on stderr by trainer.presets.resolve)."""
    from trainer.envs import env_family
    from trainer.presets.resolve import resolve_settings

    layers = parse_setting_layers(args.config, args.set)
    family = env_family(args.env_id)
    resolved = resolve_settings(args.env_id, args.algo, family, layers, cyclic=True)
    preset = resolve_settings(args.env_id, args.algo, family, layers).values
    print(json.dumps(resolved.table(), indent=2))
    print(
        f"alpha0 rule: a SEERL run's alpha0 is {resolved.values['alpha0']:g} (2x a constant "
        "preset rate, 1x a linear one, so that Eq. 1's mean over a cycle equals the preset's "
        f"mean rate over the run; --alpha0 overrides); plain, B1 and B3 runs train at the "
        f"preset's {preset.get('lr_schedule', 'constant')} rate {preset['alpha0']:g}",
        file=sys.stderr,
    )
    return 0


def log_settings(config) -> None:
    """The run's resolved settings and their sources, on stderr at the start of training."""
    from trainer.presets.resolve import format_table

    if config.resolved_settings:
        print(
            f"seerl train: {config.algo} on {config.env_id}, settings and sources:\n"
            + format_table(config.resolved_settings),
            file=sys.stderr,
        )


def measuring_cost(run_dir: Path, seconds: float) -> str:
    """One line: what measuring the snapshots cost, against this process's training time."""
    from trainer.snapshots.store import list_snapshots

    measured = [r["eval"] for r in list_snapshots(run_dir) if isinstance(r.get("eval"), dict)]
    if not measured:
        return "measured returns: none (--eval-episodes 0)"
    steps = sum(int(m["env_steps"]) for m in measured)
    spent = sum(float(m["seconds"]) for m in measured)
    share = f", {100 * spent / seconds:.1f} % of this training's {seconds:.0f} s" if seconds else ""
    return (
        f"measured returns: {len(measured)} snapshots x {measured[0]['episodes']} episodes, "
        f"{steps:,} env steps, {spent:.1f} s{share}"
    )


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
        from trainer.snapshots.store import list_snapshots

        done = len(list_snapshots(run_dir)) if run_dir.is_dir() else 0
        kept = f"{done} snapshot{'' if done == 1 else 's'} kept"
        raise KeyboardInterrupt(
            f"{kept}; continue with: seerl train --resume {shlex.quote(str(run_dir))}"
        ) from None


def run(command: str, args: argparse.Namespace) -> int:
    if command == "presets":
        return run_presets(args)
    import torch

    from seerl.bundle import read_manifest
    from seerl.selection_table import format_selection_table
    from trainer.config import TrainRequest
    from trainer.selection.select import select_and_export
    from trainer.snapshots.store import load_config
    from trainer.training.train import resolve_config, train

    if args.resume is not None:
        run_dir = Path(args.resume)
        config = load_config(run_dir)
        config.progress_bar = not args.no_progress
        members = config.members
    else:
        mixed = get_baseline(args.baseline).several_learners or args.algos is not None
        missing = [
            f
            for f, v in (
                ("ENV_ID", args.env_id),
                ("--algos" if mixed else "--algo", args.algos if mixed else args.algo),
                ("--timesteps", args.timesteps),
                ("--out", args.out),
            )
            if v is None
        ]
        if missing:
            raise ValueError(f"missing {', '.join(missing)} (or pass --resume RUN_DIR)")
        run_dir = Path(args.out)
        epsilon = check_epsilon(args.epsilon)
        _check_out(run_dir, args.force)
        config = resolve_config(
            TrainRequest(
                args.env_id,
                args.algo,
                args.timesteps,
                cycles=args.cycles,
                alpha0=args.alpha0,
                members=args.members,
                seed=args.seed,
                n_envs=args.n_envs,
                baseline=args.baseline,
                selector=args.selector,
                eval_episodes=args.eval_episodes,
                decide_episodes=args.decide_episodes,
                confirm_episodes=args.confirm_episodes,
                layers=tuple(parse_setting_layers(args.config, args.set)),
                tensorboard=args.tensorboard,
                progress_bar=not args.no_progress,
                algos=args.algos,
            )
        )
        config.epsilon = epsilon  # the run's selection setting, saved in its config.json
        config.rank_by = args.rank_by or config.rank_by  # the decision's, saved there too
        members = config.members
        if run_dir.exists() and args.force:
            shutil.rmtree(run_dir)
    log_settings(config)
    torch.set_num_threads(args.torch_threads)
    with _disk_full_is_a_user_error(run_dir), _interrupt_says_how_to_resume(run_dir):
        started = time.perf_counter()
        train(config, run_dir, resume=args.resume is not None)
        print(measuring_cost(run_dir, time.perf_counter() - started), file=sys.stderr)
        bundle = select_and_export(
            run_dir,
            members=members,
            selector=config.selector,
            beta=1.0,
            epsilon=config.epsilon,
            out_dir=run_dir / "bundle",
            progress=config.progress_bar,
        )
    print(format_selection_table(read_manifest(bundle)))
    print(f"run: {run_dir}\nbundle: {bundle}")
    return 0
