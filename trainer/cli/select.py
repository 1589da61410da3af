"""``seerl select RUN_DIR``: the command line of policy selection on a finished run."""

from __future__ import annotations

import argparse

from seerl.cli import HelpFormatter
from trainer.cli.flags import (
    add_episode_arguments,
    add_selection_arguments,
    episode_options,
    report_bundle,
)
from trainer.selection.indicator import DEFAULT_EPSILON
from trainer.selection.select import select_and_export


def build_parser(command: str = "select") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=f"seerl {command}",
        description="Re-run SEERL's policy selection on a finished run, decide the default "
        "answer on measured episodes, and write a new bundle; the run's snapshots and "
        "transitions are not modified.",
        formatter_class=HelpFormatter,
    )
    parser.add_argument("run_dir", metavar="RUN_DIR", help="run directory written by seerl train")
    add_selection_arguments(
        parser,
        members_default="the run's --members, 3 unless changed",
        selector_default=None,
        selector_default_help="the run's selector, eval-return unless changed",
    )
    parser.add_argument(
        "--seed", type=int, default=None,
        help="seed of vote ties, SAC's sampled actions and 'random' (default: the run's seed)",
    )  # fmt: skip
    parser.add_argument(
        "--t-err", type=float, default=None,
        help="T_err of Eq. 4 (default: the median |L'| over members and states)",
    )  # fmt: skip
    parser.add_argument(
        "--epsilon", type=float, default=None,
        help="match radius of Eq. 4: ||a_i - a_e|| < EPSILON on actions rescaled to [-1, 1] per "
        f"dimension (default: the run's, {DEFAULT_EPSILON:g} unless changed)",
    )  # fmt: skip
    parser.add_argument(
        "--out",
        default=None,
        metavar="BUNDLE_DIR",
        help="bundle directory (default: RUN_DIR/bundle)",
    )
    add_episode_arguments(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser


def run(command: str, args: argparse.Namespace) -> int:
    import torch

    torch.set_num_threads(1)  # small forwards of the decision's episodes: one thread is fastest

    path = select_and_export(
        args.run_dir,
        members=args.members,
        selector=args.selector,
        beta=args.beta,
        out_dir=args.out,
        strategy=args.strategy,
        seed=args.seed,
        t_err=args.t_err,
        epsilon=args.epsilon,
        **episode_options(args),
        progress=not args.quiet,
    )
    report_bundle(path)
    return 0
