"""The flags every selecting command shares (train, select, import): one declaration, one help."""

from __future__ import annotations

import argparse
from typing import Any

from trainer.selection.objective import SELECTORS

SELECTOR_HELP = (
    "how members are chosen: eval-return = the m highest measured returns; qp = the paper's QP "
    "(Eq. 8; always solved and kept in the bundle, whichever selector chose); qp-diverse = its "
    "convex variant that rewards diversity (docs/selection.md); all, last-m, top-return, random "
    "= baselines"
)


def add_selection_arguments(
    parser: argparse.ArgumentParser,
    *,
    members_default: str,
    selector_default: str | None,
    selector_default_help: str,
    selector_note: str = "",
    strategy_and_beta: bool = True,
) -> None:
    """--members, --selector and (select, import) --beta, --strategy: one declaration and one
    help text for the three commands that select; each says its own defaults."""
    parser.add_argument(
        "--members", "-m", type=int, default=None, metavar="m",
        help=f"m, members to select (default: {members_default})",
    )  # fmt: skip
    parser.add_argument(
        "--selector", choices=sorted(SELECTORS), default=selector_default,
        help=f"{SELECTOR_HELP}{selector_note} (default: {selector_default_help})",
    )  # fmt: skip
    if not strategy_and_beta:
        return
    parser.add_argument(
        "--beta", type=float, default=1.0, help="diversity weight beta of Eq. 10, in [0, 10]"
    )
    parser.add_argument(
        "--strategy", default=None,
        help="ensemble strategy for the ensemble action a_e, and the bundle default when there "
        "is no decision (default: majority_vote for discrete, average for continuous actions)",
    )  # fmt: skip


def add_episode_arguments(parser: argparse.ArgumentParser) -> None:
    """--eval-episodes, --decide-episodes, --confirm-episodes (train, select and import)."""
    parser.add_argument(
        "--eval-episodes", type=int, default=None, metavar="N",
        help="greedy episodes that measure each snapshot (its measured return; eval-return "
        "ranks by it, so 0 needs another --selector); default: the run's, else 10 (3 for Atari); "
        "0: none",
    )  # fmt: skip
    parser.add_argument(
        "--decide-episodes", type=int, default=None, metavar="D",
        help="paired episodes per candidate (each snapshot, the weight average, each strategy "
        "over the selected members): the best mean becomes the default answer; default: the "
        "run's, else 20 (5 for Atari); 0: no decision, the strategy over the selected members",
    )  # fmt: skip
    parser.add_argument(
        "--confirm-episodes", type=int, default=None, metavar="F",
        help="fresh episodes that re-measure the winner and the last snapshot; default: the "
        "run's, else 20 (5 for Atari)",
    )  # fmt: skip
    parser.add_argument(
        "--rank-by", choices=("mean", "cvar10"), default=None,
        help="what the decision ranks candidates by: the mean return, or cvar10, the mean of "
        "the worst 10%% of episodes (for a task where a failure costs more than an average "
        "gains); default: the run's, else mean",
    )  # fmt: skip


def episode_options(args: argparse.Namespace) -> dict[str, Any]:
    """The episode counts and the ranking :func:`add_episode_arguments` declares, as keyword
    arguments."""
    return {
        "eval_episodes": args.eval_episodes,
        "decide_episodes": args.decide_episodes,
        "confirm_episodes": args.confirm_episodes,
        "rank_by": args.rank_by,
    }


def report_bundle(path) -> None:
    """The selection table of the bundle a command wrote, and where it is."""
    from seerl.bundle import read_manifest
    from seerl.selection_table import format_selection_table

    print(format_selection_table(read_manifest(path)))
    print(f"bundle written to {path}")
