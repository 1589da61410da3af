"""The decision: serve what wins, measured (docs/selection.md).

Every candidate of a bundle is played on D paired decision episodes: each snapshot alone, the
weight average of the selected snapshots (a ``weight-average`` member, when the bundle has one),
and each strategy of the action kind over the selected members. The best mean return wins; the
winner and the run's last snapshot are then re-measured on F fresh confirmation episodes, on
seeds disjoint from every earlier one (``seerl.episodes.SEED_RANGES``), so the served default's
number is not the number it was chosen on. Ties go to the earlier candidate in the order above
reversed: the strategies first (the bundle's default strategy first), then the weight average,
then the snapshots from the last one back.

The bundle's default answer becomes the winner (``default_strategy`` and ``default_members`` in
the manifest, ``seerl.served``'s rule); every strategy and member subset stays available per
request, and ``qp``'s own choice is kept in ``selection.json`` beside it.
"""

from __future__ import annotations

import os
import time
from typing import Any

from seerl.episodes import Candidate, Episodes, episode_seeds, play
from seerl.random_streams import own_random_streams
from seerl.served import ServedEnsemble
from seerl.tail import RANK_BY, cvar, rank_value

# Per-candidate keys the manifest keeps; selection.json keeps the episodes too.
TABLE_KEYS = (
    "name", "kind", "strategy", "members", "episodes", "mean", "std", "ci95", "cvar10"
)  # fmt: skip


def candidates_for(served: ServedEnsemble, chosen: list[int]) -> list[Candidate]:
    """The decision's candidates, in tie-break order (see the module docstring).

    ``served`` holds every member of the bundle (``members="all"``); ``chosen``: the selected
    snapshot indices, which the strategies aggregate.
    """
    records = {int(r["index"]): r for r in served.bundle.members}
    default = served.default_strategy
    out: list[Candidate] = []
    if len(chosen) > 1:  # over one member every strategy is that member
        names = [default, *[s for s in served.strategies if s != default]]
        out += [Candidate(name, name, tuple(chosen), "strategy") for name in names]
    averages = [i for i, r in records.items() if r.get("kind") == "weight-average"]
    for index in averages:
        out.append(Candidate("weight average", default, (index,), "weight-average"))
    snapshots = [i for i, r in records.items() if r.get("kind", "snapshot") == "snapshot"]
    for index in sorted(snapshots, key=lambda i: _cycle(records[i], i), reverse=True):
        out.append(Candidate(f"snapshot {index}", default, (index,), "snapshot"))
    return out


def _cycle(record: dict, index: int) -> tuple[int, int]:
    return (int(record.get("cycle") or 0), index)


def last_snapshot(served: ServedEnsemble) -> Candidate:
    """The run's last snapshot alone (the latest cycle), the reference every winner must beat."""
    records = [r for r in served.bundle.members if r.get("kind", "snapshot") == "snapshot"]
    last = max(records, key=lambda r: _cycle(r, int(r["index"])))
    index = int(last["index"])
    return Candidate(f"snapshot {index}", served.default_strategy, (index,), "snapshot")


def _winner(results: list[Episodes], rank_by: str = "mean") -> Episodes:
    """The best candidate by ``rank_by`` (``seerl.tail``); ties keep the earlier candidate."""
    best, best_value = results[0], rank_value(results[0].returns, rank_by)
    for r in results[1:]:
        value = rank_value(r.returns, rank_by)
        if value > best_value:
            best, best_value = r, value
    return best


def _table(results: list[Episodes]) -> tuple[list[dict], list[dict]]:
    """(the manifest's rows, selection.json's rows with the episodes)."""
    full = [{**r.summary(), "cvar10": cvar(r.returns)} for r in results]
    return [{k: row[k] for k in TABLE_KEYS} for row in full], full


@own_random_streams()  # loading and playing the candidates leave the caller's streams alone
def decide(
    bundle_dir: str | os.PathLike,
    *,
    chosen: list[int],
    selector: str,
    decide_episodes: int,
    confirm_episodes: int,
    rank_by: str = "mean",
    progress: bool = False,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Play the candidates of the bundle at ``bundle_dir``; (manifest record, selection.json's).

    Both records name the winner (``name``, ``kind``, ``strategy``, ``members``), the selector
    that chose the members, D and F with their seeds, the candidates' table and the
    confirmation table (mean, sample std, 95 % t-interval of the mean; selection.json's also
    every episode's return, length and seed), and the cost in env steps (and, in the manifest's
    record only, seconds: selection.json holds nothing that differs between two identical runs,
    so the bundle id of identical episodes is the same). ``rank_by``: the winner has the best
    mean return, or (``cvar10``) the best mean of its worst 10 % of episodes.
    """
    if rank_by not in RANK_BY:
        raise ValueError(f"unknown rank_by {rank_by!r}; choose from {list(RANK_BY)}")
    if decide_episodes < 1:
        raise ValueError(f"the decision needs at least 1 episode, got {decide_episodes}")
    start = time.perf_counter()
    served = ServedEnsemble.load(bundle_dir, members="all")
    env = served.bundle.manifest["env"]
    candidates = candidates_for(served, chosen)
    decision_seeds = episode_seeds("decision", decide_episodes)
    results = play(
        served, env, candidates, decision_seeds, progress=progress, desc="decision episodes"
    )
    winner = _winner(results, rank_by)
    confirmed: list[Episodes] = []
    confirmation_seeds = episode_seeds("confirmation", confirm_episodes)
    if confirm_episodes > 0:
        reference = last_snapshot(served)
        again = [winner.candidate]
        if reference.members != winner.candidate.members:
            again.append(reference)
        confirmed = play(
            served, env, again, confirmation_seeds, progress=progress, desc="confirmation"
        )
    rows, full_rows = _table(results)
    confirm_rows, confirm_full = _table(confirmed)
    for row in [*full_rows, *confirm_full]:
        row.pop("seconds")  # wall time: the manifest's total only, selection.json is reproducible
    pick = winner.candidate
    record: dict[str, Any] = {
        "winner": {
            "name": pick.name,
            "kind": pick.kind,
            "strategy": winner.strategy,
            "members": list(winner.members),
        },
        "selector": selector,
        "rank_by": rank_by,
        "chosen": list(chosen),
        "decide_episodes": decide_episodes,
        "confirm_episodes": confirm_episodes,
        "decision_seeds": _span(decision_seeds),
        "confirmation_seeds": _span(confirmation_seeds),
        "env_steps": sum(r.env_steps for r in [*results, *confirmed]),
        "seconds": time.perf_counter() - start,
        "candidates": rows,
        "confirmation": confirm_rows,
    }
    full = {k: v for k, v in record.items() if k != "seconds"}
    return record, {**full, "candidates": full_rows, "confirmation": confirm_full}


def _span(seeds: list[int]) -> list[int] | None:
    """[first, last] of a contiguous seed range; None when empty."""
    return [seeds[0], seeds[-1]] if seeds else None
