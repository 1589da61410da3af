"""``seerl select``: policy selection on a finished run, written as a new bundle (docs/selection.md).

Reads RUN_DIR's config, snapshots and sampled transitions (never writes them), evaluates every
snapshot with its own networks and its own learner's formulas (``trainer.learners.error_terms``; in a mixed
run, B2, each snapshot loads with its own learner class, ``trainer.snapshots.store.snapshot_algo``), selects
m members (``trainer.selection.objective``) and writes the bundle with ``trainer.selection.bundle.write_run_bundle``,
which builds it in a temporary directory and renames it into place. Every check runs before
anything is written.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from tqdm import tqdm

from seerl.rundir import measured_return
from seerl.strategies import get_strategy, strategies_for
from seerl.tail import RANK_BY
from trainer.selection.indicator import check_epsilon
from trainer.selection.objective import BETA_RANGE, SELECTORS, SelectionResult, select, validate

if TYPE_CHECKING:
    from trainer.selection.bundle import BundleContent

DEFAULT_BUNDLE = "bundle"


def _check_out_dir(run_dir: Path, out_dir: Path) -> None:
    """Refuse a bundle target that would replace the run or a directory that is not a bundle."""
    run, out = run_dir.resolve(), out_dir.resolve()
    if out == run or out in run.parents or (run / "snapshots") in (out, *out.parents):
        raise ValueError(f"--out {out_dir} would overwrite the run directory {run_dir}")
    if out.exists() and (
        not out.is_dir() or (any(out.iterdir()) and not (out / "manifest.json").is_file())
    ):
        raise FileExistsError(f"--out {out_dir} exists and is not a bundle; choose another path")


def _check_strategy(strategy: str | None, discrete: bool) -> None:
    if strategy is None:
        return
    kind = "discrete" if discrete else "continuous"
    if get_strategy(strategy).kind != kind:  # get_strategy raises on an unknown name
        raise ValueError(
            f"strategy {strategy!r} does not fit a {kind} action space; "
            f"choose from {strategies_for(kind)}"
        )


def _box_bounds(action_space: Any) -> tuple[np.ndarray | None, np.ndarray | None, bool]:
    discrete = not hasattr(action_space, "low")
    if discrete:
        return None, None, True
    return np.asarray(action_space.low), np.asarray(action_space.high), False


def run_seed(config: Any, seed: int | None) -> int:
    """The selection seed: ``seed``, or the run's own seed when None."""
    return int(config.seed) if seed is None else int(seed)


def run_selection(
    run_dir: str | os.PathLike,
    *,
    members: int | None = None,
    selector: str | None = None,
    beta: float = 1.0,
    strategy: str | None = None,
    seed: int | None = None,
    t_err: float | None = None,
    epsilon: float | None = None,
    eval_episodes: int | None = None,
    progress: bool = True,
) -> tuple[SelectionResult, list[dict], Any]:
    """Evaluate every snapshot of a run and select; returns (result, snapshot records, config).

    ``seed`` (default: the run's own seed) seeds a_e's vote ties, SAC's sampled actions and the
    random selector, so runs of different seeds draw different random subsets. A snapshot's
    measured return is read from its record (``eval``, written at training time); when the
    selector is ``eval-return`` and a snapshot has none, it is measured here on
    ``eval_episodes`` episodes (default: the run's, else the env family's) and put in the
    returned record, never in the run directory.
    """
    from trainer.learners.error_terms import (
        evaluate_snapshot,  # torch + SB3: only when selection runs
    )
    from trainer.snapshots.measure import (
        check_measured_selector,
        episode_defaults,
        measure_model,
    )
    from trainer.snapshots.store import (
        TRANSITIONS,
        list_snapshots,
        load_config,
        load_snapshot_model,
        load_transitions,
        snapshot_algo,
    )

    run_dir = Path(run_dir)
    config = load_config(run_dir)
    seed = run_seed(config, seed)
    m = config.members if members is None else int(members)
    selector = config.selector if selector is None else selector
    check_measured_selector(selector, eval_episodes)  # an explicit 0 here; the run's 0 is default
    epsilon = config.epsilon if epsilon is None else check_epsilon(epsilon)
    records = list_snapshots(run_dir)
    if not records:
        raise ValueError(f"{run_dir}: the run has no complete snapshot to select from")
    validate(len(records), m, float(beta), selector)
    if not (run_dir / TRANSITIONS).is_file():
        raise ValueError(f"{run_dir}: no {TRANSITIONS}; selection needs the run's transitions")
    transitions = load_transitions(run_dir)
    if len(transitions.rewards) == 0:
        raise ValueError(f"{run_dir}/{TRANSITIONS} holds no transitions")

    evaluations: list[Any] = []
    low, high, discrete = None, None, True
    # disable=None: no bar when stderr is not a terminal. A bar's last state is drawn by its last
    # update and again by close(); a terminal overwrites the one with the other, a log file (CI,
    # `| tee`, nohup) keeps both lines, and the bar reads as printed twice.
    bar = tqdm(
        records,
        desc="evaluating snapshots",
        unit="snapshot",
        disable=None if progress else True,
        leave=False,
    )
    n_measure = eval_episodes if eval_episodes is not None else config.eval_episodes
    if not n_measure:
        n_measure = episode_defaults(config.family).measure
    for record in bar:
        model, normalization = load_snapshot_model(run_dir, int(record["cycle"]))
        if selector == "eval-return" and measured_return(record) is None:
            algo = snapshot_algo(config, record)
            record["eval"] = measure_model(
                model, algo, config.env, normalization, episodes=n_measure
            )
        if not evaluations:
            low, high, discrete = _box_bounds(model.action_space)
            _check_strategy(strategy, discrete)
        # each member is evaluated with its own learner's formula (a mixed run has several)
        evaluations.append(
            evaluate_snapshot(
                model,
                snapshot_algo(config, record),
                transitions,
                normalization,
                seed=seed,
            )
        )
    result = select(
        evaluations,
        returns=[r.get("train_return") for r in records],
        measured=[measured_return(r) for r in records],
        m=m,
        beta=float(beta),
        selector=selector,
        strategy=strategy,
        low=low,
        high=high,
        discrete=discrete,
        seed=seed,
        t_err=t_err,
        epsilon=epsilon,
    )
    return result, records, config


def select_and_export(
    run_dir: str | os.PathLike,
    *,
    members: int | None = None,
    selector: str | None = None,
    beta: float = 1.0,
    out_dir: str | os.PathLike | None = None,
    strategy: str | None = None,
    seed: int | None = None,
    t_err: float | None = None,
    epsilon: float | None = None,
    eval_episodes: int | None = None,
    decide_episodes: int | None = None,
    confirm_episodes: int | None = None,
    rank_by: str | None = None,
    progress: bool = True,
) -> Path:
    """Select m members of RUN_DIR's snapshots, decide the default answer, write the bundle.

    Args:
        run_dir: a run directory written by ``seerl train`` (or ``seerl import``).
        members: m; default the run's own setting (config ``members``, 3 unless changed).
        selector: a key of SELECTORS; default the run's (``eval-return`` unless changed).
        beta: diversity weight of Eq. 10, in [0, 10].
        out_dir: bundle directory; default RUN_DIR/bundle (replaced atomically).
        strategy: ensemble strategy for a_e, the first candidate strategy of the decision, and
            the default strategy when there is no decision.
        seed: seeds a_e's vote ties, SAC's sampled actions and the random selector (default:
            the run's seed).
        t_err: Eq. 4's threshold (default: median |L'| over members and states).
        epsilon: Eq. 4's match radius on actions rescaled to [-1, 1] per dimension (default:
            the run's ``epsilon``, 0.01 unless changed).
        eval_episodes: episodes that measure a snapshot that has no measured return yet.
        decide_episodes: D, episodes per candidate of the decision (``trainer.selection.decision``);
            0 keeps the selection's default (``strategy`` over the selected members).
        confirm_episodes: F, fresh episodes that re-measure the winner and the last snapshot.
        (The three default to the run's settings, else the env family's.)
        rank_by: what the decision ranks candidates by, ``mean`` or ``cvar10`` (the mean of the
            worst 10 % of episodes); default the run's, else ``mean``.
    """
    from trainer.selection.bundle import build_run_bundle
    from trainer.snapshots.measure import check_episode_counts, episode_defaults

    run_dir = Path(run_dir)
    if selector is not None and selector not in SELECTORS:
        raise ValueError(f"unknown selector {selector!r}; choose from {sorted(SELECTORS)}")
    if not (BETA_RANGE[0] <= float(beta) <= BETA_RANGE[1]):
        raise ValueError(f"beta must be in [{BETA_RANGE[0]:g}, {BETA_RANGE[1]:g}]; got {beta}")
    if strategy is not None:
        get_strategy(strategy)  # unknown name: ValueError listing the strategies
    if epsilon is not None:
        check_epsilon(epsilon)
    if rank_by is not None and rank_by not in RANK_BY:
        raise ValueError(f"unknown rank_by {rank_by!r}; choose from {list(RANK_BY)}")
    check_episode_counts(
        eval_episodes=eval_episodes,
        decide_episodes=decide_episodes,
        confirm_episodes=confirm_episodes,
    )
    out = Path(out_dir) if out_dir is not None else run_dir / DEFAULT_BUNDLE
    _check_out_dir(run_dir, out)
    result, records, config = run_selection(
        run_dir,
        members=members,
        selector=selector,
        beta=beta,
        strategy=strategy,
        seed=seed,
        t_err=t_err,
        epsilon=epsilon,
        eval_episodes=eval_episodes,
        progress=progress,
    )
    selection = result.to_json()
    # Positions in `records` are snapshot order; member index = cycle - 1 (snapshot.json "index").
    indices = [int(r["index"]) for r in records]
    from trainer.snapshots.store import snapshot_algo

    selection.update(
        algo=config.algo,
        member_algorithms=[snapshot_algo(config, r) for r in records],
        env_id=config.env_id,
        snapshots=indices,
        chosen=[indices[p] for p in result.chosen],
        seed=run_seed(config, seed),
    )
    content = build_run_bundle(
        run_dir,
        chosen=selection["chosen"],
        weights=[float(x) for x in result.weights],
        selection=selection,
        default_strategy=strategy,
    )
    for member in content.manifest["members"]:  # measured here when the run had none
        if member.get("kind", "snapshot") == "snapshot":
            position = indices.index(int(member["index"]))
            member["measured_return"] = measured_return(records[position])
    defaults = episode_defaults(config.family)
    d = _episodes(decide_episodes, config.decide_episodes, defaults.decide)
    f = _episodes(confirm_episodes, config.confirm_episodes, defaults.confirm)
    if d > 0:
        rank = str(rank_by or getattr(config, "rank_by", None) or "mean")
        decide_into(content, out, d, f, rank_by=rank, progress=progress)
    return content.write(out)


def _episodes(given: int | None, run: int | None, family: int) -> int:
    """An episode count: the flag's, else the run's, else the env family's default."""
    for value in (given, run):
        if value is not None:
            return int(value)
    return family


def decide_into(
    content: BundleContent, out: Path, decide_episodes: int, confirm_episodes: int, *,
    rank_by: str = "mean", progress: bool,
) -> None:  # fmt: skip
    """Play the decision on a scratch copy of the bundle (beside ``out``) and record it in
    ``content``: the manifest's ``decision``, ``default_strategy`` and ``default_members``, and
    the full tables in selection.json."""
    import shutil

    from seerl.atomic import scratch_dir
    from trainer.selection.decision import decide

    scratch = scratch_dir(out.parent, f".{out.name}.decision-")  # a killed decision's goes
    try:
        path = content.write(scratch / "bundle")
        record, full = decide(
            path,
            chosen=list(content.selection["chosen"]),
            selector=str(content.selection["selector"]),
            decide_episodes=decide_episodes,
            confirm_episodes=confirm_episodes,
            rank_by=rank_by,
            progress=progress,
        )
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    winner = record["winner"]
    content.manifest["decision"] = record
    content.manifest["default_strategy"] = winner["strategy"]
    content.manifest["default_members"] = winner["members"]
    content.selection["decision"] = full
