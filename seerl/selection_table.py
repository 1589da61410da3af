"""Who the selection chose and why, read from a bundle manifest (``seerl train``/``select`` print
it, ``seerl report`` labels its weights plot with it).

The QP of Eq. 8 often puts all its weight on fewer than m snapshots; ``top_m`` then fills the
remaining places in rank order (ties at weight 0 go to the later snapshot). Those members are in
the bundle with weight 0: every strategy uses them except ``weighted_average``, which then equals
the members of positive weight alone. The table says so instead of leaving ``chosen: [1, 2]``
next to ``weights: [0, 0, 1]`` unexplained.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from seerl.bundle import member_algorithm

MAX_ROWS = 20  # past this many snapshots the table lists the chosen and weighted ones only
# A weight this close to 0 is 0: the QP's polish returns exact zeros off its support; an interior
# point solution keeps ~1e-12 there.
ZERO_WEIGHT = 1e-9

# selector -> why a chosen member is in (besides the QP's own reasons below)
CHOSEN_BECAUSE = {
    "eval-return": "top-m measured return",
    "top-return": "top-m training return",
    "last-m": "one of the last m snapshots",
    "all": "all snapshots kept",
    "random": "random draw",
}


@dataclass(frozen=True)
class MemberRow:
    """One snapshot of the run as the selection saw it."""

    index: int
    cycle: int | None
    step: int | None
    train_return: float | None
    measured_return: float | None  # mean of its greedy episodes (None: not measured)
    weight: float
    chosen: bool
    why: str


def member_rows(manifest: Mapping[str, Any]) -> list[MemberRow]:
    """A row per member of the manifest with the reason it is (or is not) chosen."""
    selector = str((manifest.get("selection") or {}).get("selector", "qp"))
    rows = []
    for member in manifest.get("members") or []:
        weight = float(member.get("weight") or 0.0)
        chosen = bool(member.get("selected"))
        if member.get("kind") == "weight-average":
            why = f"weight average of {_listing(member.get('averages') or [], 'member')}"
        elif not chosen:
            why = "not chosen"
        elif selector != "qp":
            why = CHOSEN_BECAUSE.get(selector, f"chosen by {selector}")
        elif weight > ZERO_WEIGHT:
            why = "top-m weight"
        else:
            why = "weight 0: filled by rank (ties go to the later snapshot)"
        ret = member.get("train_return")
        measured = member.get("measured_return")
        rows.append(
            MemberRow(
                index=int(member["index"]),
                cycle=None if member.get("cycle") is None else int(member["cycle"]),
                step=None if member.get("step") is None else int(member["step"]),
                train_return=float(ret) if isinstance(ret, int | float) else None,
                measured_return=float(measured) if isinstance(measured, int | float) else None,
                weight=weight,
                chosen=chosen,
                why=why,
            )
        )
    return rows


def zero_weight_note(rows: Sequence[MemberRow], selector: str = "qp") -> str | None:
    """One line when the QP put all its weight on fewer members than were chosen, else None."""
    chosen = [r for r in rows if r.chosen]
    weighted = [r.index for r in chosen if r.weight > ZERO_WEIGHT]
    if selector != "qp" or not chosen or len(weighted) == len(chosen):
        return None
    filled = [r.index for r in chosen if r.weight <= ZERO_WEIGHT]
    uses = (
        f"member {weighted[0]} alone"
        if len(weighted) == 1
        else f"members {_listing(weighted)} only"
    )
    return (
        f"note: the QP put all its weight on {len(weighted)} of the m = {len(chosen)} chosen "
        f"members ({_listing(weighted)}); {_listing(filled, 'member')} "
        f"{'was' if len(filled) == 1 else 'were'} filled in by rank at weight 0: "
        f"weighted_average acts as {uses}, the other strategies use all {len(chosen)}"
    )


def _listing(indices: Sequence[int], noun: str = "") -> str:
    words = ", ".join(str(i) for i in indices)
    if not noun:
        return words
    return f"{noun}{'s' if len(indices) != 1 else ''} {words}"


def _text(value: float | None, fmt: str) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "?"
    return format(value, fmt)


def format_selection_table(manifest: Mapping[str, Any]) -> str:
    """The table ``seerl train`` and ``seerl select`` end with (plain text, one line per member)."""
    summary = manifest.get("selection") or {}
    selector = str(summary.get("selector", "qp"))
    rows = member_rows(manifest)
    n_chosen = sum(r.chosen for r in rows)
    n_snapshots = sum(
        m.get("kind", "snapshot") == "snapshot" for m in manifest.get("members") or []
    )
    title = (
        f"selection: {selector}, m = {n_chosen} of M = {n_snapshots} "
        f"snapshot{'' if n_snapshots == 1 else 's'}"
    )
    if selector == "qp" and summary.get("beta") is not None:
        title += f", beta = {float(summary['beta']):g}"
    if selector != "qp":
        title += "; weight = the QP's w (Eq. 8), solved and kept beside the selector's choice"
    header = (
        "member", "cycle", "step", "train return", "measured return", "weight", "chosen", "why",
    )  # fmt: skip
    shown = rows
    if len(rows) > MAX_ROWS:
        shown = [r for r in rows if r.chosen or r.weight > ZERO_WEIGHT]
    lines = [header] + [
        (
            str(r.index),
            _text(r.cycle, "d"),
            _text(r.step, "d"),
            _text(r.train_return, ".2f"),
            _text(r.measured_return, ".2f"),
            f"{r.weight:.3f}",
            "yes" if r.chosen else "no",
            r.why,
        )
        for r in shown
    ]
    widths = [max(len(line[i]) for line in lines) for i in range(len(header))]
    body = [
        "  ".join(
            cell.ljust(w) if i >= len(header) - 2 else cell.rjust(w)
            for i, (cell, w) in enumerate(zip(line, widths, strict=True))
        ).rstrip()
        for line in lines
    ]
    if len(shown) < len(rows):
        body.append(f"({len(rows) - len(shown)} more snapshots: weight 0, not chosen)")
    note = zero_weight_note(rows, selector)
    learners = sorted(
        {
            str(name)
            for m in manifest.get("members") or []
            if m.get("kind", "snapshot") == "snapshot"
            and (name := member_algorithm(manifest, m)) is not None
        }
    )
    if len(learners) > 1 and summary.get("n_states") != 0:
        body.append(
            f"note: the QP's weights compare error terms of {', '.join(learners)}, each its own "
            "learner's formula (TD errors, advantage terms): they are not on one scale"
        )
    decision = manifest.get("decision")
    tail = [format_decision_table(decision)] if isinstance(decision, Mapping) else []
    return "\n".join([title, *body, *([note] if note else []), *tail])


def _row_text(row: Mapping[str, Any]) -> tuple[str, ...]:
    ci = row.get("ci95") or [None, None]
    return (
        str(row.get("name")),
        ",".join(str(i) for i in row.get("members") or []),
        _text(row.get("mean"), ".2f"),
        _text(row.get("std"), ".2f"),
        f"[{_text(ci[0], '.2f')}, {_text(ci[1], '.2f')}]",
    )


def _aligned(header: tuple[str, ...], rows: list[tuple[str, ...]]) -> list[str]:
    lines = [header, *rows]
    widths = [max(len(line[i]) for line in lines) for i in range(len(header))]
    return [
        "  ".join(
            cell.ljust(w) if i < 2 else cell.rjust(w)
            for i, (cell, w) in enumerate(zip(line, widths, strict=True))
        ).rstrip()
        for line in lines
    ]


def format_decision_table(decision: Mapping[str, Any]) -> str:
    """The decision (``trainer.selection.decision``): every candidate's decision episodes, the winner, and
    the confirmation of the winner and the last snapshot on fresh episodes."""
    winner = decision.get("winner") or {}
    header = ("candidate", "members", "mean", "std", "95 % interval")
    seeds = decision.get("decision_seeds") or ["?", "?"]
    lines = [
        f"decision: {decision.get('decide_episodes')} paired episodes per candidate (reset seeds "
        f"{seeds[0]}..{seeds[-1]}), the best mean is served by default"
    ]
    rows = []
    for row in decision.get("candidates") or []:
        text = _row_text(row)
        mark = "  <- served by default" if row.get("name") == winner.get("name") else ""
        rows.append((text[0] + mark, *text[1:]))
    lines += _aligned(header, rows)
    confirmation = decision.get("confirmation") or []
    if confirmation:
        seeds = decision.get("confirmation_seeds") or ["?", "?"]
        lines.append(
            f"confirmation: {decision.get('confirm_episodes')} fresh episodes (reset seeds "
            f"{seeds[0]}..{seeds[-1]}, disjoint from the decision's)"
        )
        lines += _aligned(header, [_row_text(r) for r in confirmation])
    steps, seconds = decision.get("env_steps"), decision.get("seconds")
    if isinstance(steps, int) and isinstance(seconds, int | float):
        lines.append(f"decision cost: {steps:,} env steps, {seconds:.1f} s")
    return "\n".join(lines)
