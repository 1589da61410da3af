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

MAX_ROWS = 20  # past this many snapshots the table lists the chosen and weighted ones only
# A weight this close to 0 is 0: the QP's polish returns exact zeros off its support; an interior
# point solution keeps ~1e-12 there.
ZERO_WEIGHT = 1e-9

# selector -> why a chosen member is in (besides the QP's own reasons below)
CHOSEN_BECAUSE = {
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
        if not chosen:
            why = "not chosen"
        elif selector != "qp":
            why = CHOSEN_BECAUSE.get(selector, f"chosen by {selector}")
        elif weight > ZERO_WEIGHT:
            why = "top-m weight"
        else:
            why = "weight 0: filled by rank (ties go to the later snapshot)"
        ret = member.get("train_return")
        rows.append(
            MemberRow(
                index=int(member["index"]),
                cycle=None if member.get("cycle") is None else int(member["cycle"]),
                step=None if member.get("step") is None else int(member["step"]),
                train_return=float(ret) if isinstance(ret, int | float) else None,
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
    title = (
        f"selection: {selector}, m = {n_chosen} of M = {len(rows)} "
        f"snapshot{'' if len(rows) == 1 else 's'}"
    )
    if selector == "qp" and summary.get("beta") is not None:
        title += f", beta = {float(summary['beta']):g}"
    header = ("member", "cycle", "step", "train return", "weight", "chosen", "why")
    shown = rows
    if len(rows) > MAX_ROWS:
        shown = [r for r in rows if r.chosen or r.weight > ZERO_WEIGHT]
    lines = [header] + [
        (
            str(r.index),
            _text(r.cycle, "d"),
            _text(r.step, "d"),
            _text(r.train_return, ".2f"),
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
    return "\n".join([title, *body, *([note] if note else [])])
