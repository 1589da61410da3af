"""The ``seerl`` console script.

Each subcommand lives with its part of the project (``trainer``, ``server``, ``clients``) and is
imported only when asked for, so ``seerl serve`` never imports a training library and
``seerl --help`` imports nothing heavy. A command module provides
``build_parser(command) -> argparse.ArgumentParser`` and ``run(command, args) -> int``.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from seerl import __version__

# command -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "train": (
        "trainer.cli.train",
        "train one agent with a cyclic cosine learning rate; write snapshots and a bundle",
    ),
    "presets": (
        "trainer.cli.train",
        "print the hyperparameters a training run would use (RL Zoo's per env id), with sources",
    ),
    "select": (
        "trainer.cli.select",
        "re-run policy selection on a run directory and write a new bundle",
    ),
    "import": (
        "trainer.cli.imports",
        "bundle Stable-Baselines3 models trained elsewhere (.zip) into one ensemble",
    ),
    "export": (
        "seerl.graph.cli",
        "write the ensemble as one ONNX graph: normalisation, members, strategy, clipping",
    ),
    "prune": (
        "seerl.prune",
        "write a bundle holding only the members it serves (smaller, same answers)",
    ),
    "serve": ("server.cli", "serve a bundle over HTTP (POST /act) with a per-request strategy"),
    "evaluate": ("clients.cli", "step an environment against a server or a bundle, per strategy"),
    "report": ("clients.cli", "plots of a run: LR schedule, training curve, KL heatmap, weights"),
    "experiment": (
        "trainer.cli.experiment",
        "run a grid of trainings/evaluations (locally or on Ray)",
    ),
}


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Every command's help: "(default: X)" after an option, unless its help already says its
    default or there is none worth showing (None, False, an empty list, suppressed)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (
            "default" in text
            or default is None
            or default is False
            or default == []
            or default is argparse.SUPPRESS
        ):
            return text
        return super()._get_help_string(action) or text


class CommandError(Exception):
    """Raised by a command for a user error: printed as one line, exit status 2."""


def _top_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="seerl",
        description="SEERL: Sample Efficient Ensemble Reinforcement Learning (Saphal et al., 2021).",
        epilog="Run 'seerl COMMAND --help' for the options of one command.",
    )
    parser.add_argument("--version", action="version", version=f"seerl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_text) in COMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in COMMANDS:
        parser = _top_parser()
        if not argv:
            parser.print_help()
            return 2
        parser.parse_args(argv)  # prints help/version or an error naming the commands
        return 2
    command, rest = argv[0], argv[1:]
    module = importlib.import_module(COMMANDS[command][0])
    parser = module.build_parser(command)
    args = parser.parse_args(rest)
    try:
        return int(module.run(command, args) or 0)
    except (CommandError, ValueError, FileNotFoundError, FileExistsError) as exc:
        print(f"seerl {command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        # A command may say how to continue (``seerl train``: the --resume command).
        print(f"seerl {command}: interrupted{f'; {exc}' if str(exc) else ''}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    # ``python -m seerl.cli`` runs this file as __main__; go through the imported module so that
    # its CommandError is the one the commands raise.
    from seerl.cli import main as _main

    raise SystemExit(_main())
