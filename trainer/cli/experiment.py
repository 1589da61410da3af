"""``seerl experiment GRID.toml``: the command line of experiment grids."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from trainer.experiments.grid import METHODS, SUMMARY, load_grid, only_envs
from trainer.experiments.runner import run_grid


def build_parser(command: str = "experiment") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=f"seerl {command}",
        description="Run a grid of trainings and evaluations (envs x algos x seeds x methods), "
        "each in its own directory, then write summary.md / summary.json. Finished runs "
        "(done.json) are skipped, so an interrupted grid resumes.",
        epilog="methods: " + "; ".join(f"{k}: {m.help}" for k, m in METHODS.items()),
    )
    parser.add_argument("grid", type=Path, metavar="GRID.toml", help="the grid file")
    parser.add_argument(
        "--out", type=Path, default=None, help="output directory (default runs/GRID-NAME)"
    )
    parser.add_argument(
        "--env",
        action="append",
        default=None,
        metavar="ENV_ID",
        help="run only this env's runs of the grid (repeat for several; default: all)",
    )
    parser.add_argument("--ray", action="store_true", help="run every run as a Ray task (1 CPU)")
    parser.add_argument(
        "--address", default=None, help="Ray cluster to join (auto, HOST:6379); default local Ray"
    )
    parser.add_argument(
        "--num-cpus", type=int, default=None, help="CPUs of a local Ray (default: all)"
    )
    return parser


def run(command: str, args: argparse.Namespace) -> int:
    if (args.address or args.num_cpus is not None) and not args.ray:
        raise ValueError("--address/--num-cpus only apply with --ray")
    grid = load_grid(args.grid)
    if args.env:
        grid = only_envs(grid, args.env)
    out = args.out if args.out is not None else Path("runs") / args.grid.stem
    summary = run_grid(grid, out, use_ray=args.ray, address=args.address, num_cpus=args.num_cpus)
    print(f"summary: {out / (SUMMARY + '.md')}", file=sys.stderr)
    return 1 if summary["failed"] else 0
