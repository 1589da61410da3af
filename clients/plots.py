"""The plots of ``seerl report`` and ``seerl evaluate --plot``: matplotlib (Agg), one PNG each.

Every figure has the same pixel size (``FIGSIZE`` at ``DPI``) so a report reads as a set.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from seerl.selection_table import ZERO_WEIGHT

FIGSIZE = (8.0, 4.5)  # inches
DPI = 100  # -> 800 x 450 pixels
CHOSEN_COLOR, OTHER_COLOR = "tab:orange", "tab:gray"
KIND_COLORS = {"strategy": "tab:blue", "member": "tab:gray", "last_snapshot": "tab:red"}


def _figure(size: tuple[float, float] = FIGSIZE):
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=size, dpi=DPI, layout="constrained")
    return plt, fig, ax


def _save(plt, fig, path: str | os.PathLike) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=DPI)
    plt.close(fig)
    return out


def _snapshot_marks(ax, steps: Sequence[float], label: str = "snapshot") -> None:
    for i, step in enumerate(steps):
        ax.axvline(
            step, color="tab:red", ls="--", lw=0.8, alpha=0.7, label=label if i == 0 else None
        )


def plot_lr_schedule(
    steps: np.ndarray,
    lrs: np.ndarray,
    path: str | os.PathLike,
    *,
    snapshot_steps: Sequence[float] = (),
    source: str = "progress.csv",
    schedule: tuple[np.ndarray, np.ndarray] | None = None,
) -> Path:
    """Learning rate against env step, with a dashed line at each snapshot; ``schedule`` (t, lr)
    overlays Eq. 1 computed from the run's config."""
    plt, fig, ax = _figure()
    if schedule is not None:
        ax.plot(*schedule, color="tab:gray", lw=1.0, alpha=0.8, label="Eq. 1 (config.json)")
    ax.plot(steps, lrs, color="tab:blue", lw=1.5, marker="." if len(steps) < 200 else None,
            label=f"learning rate ({source})")  # fmt: skip
    _snapshot_marks(ax, snapshot_steps)
    ax.set(xlabel="env step", ylabel="learning rate", title="Cyclic cosine learning rate")
    ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 3))
    ax.legend(loc="upper right")
    ax.grid(alpha=0.3)
    return _save(plt, fig, path)


def plot_training_curve(
    steps: np.ndarray,
    returns: np.ndarray,
    path: str | os.PathLike,
    *,
    cycle_steps: Sequence[float] = (),
    snapshot_returns: Sequence[tuple[float, float]] = (),
) -> Path:
    """Mean training episode return against env step, cycle boundaries dashed, snapshots dotted."""
    plt, fig, ax = _figure()
    ax.plot(steps, returns, color="tab:blue", lw=1.5, label="mean episode return")
    _snapshot_marks(ax, cycle_steps, label="cycle end (snapshot)")
    if snapshot_returns:
        xs, ys = zip(*snapshot_returns, strict=True)
        ax.scatter(xs, ys, color="tab:red", zorder=3, label="snapshot return")
    ax.set(xlabel="env step", ylabel="return", title="Training return")
    ax.legend(loc="lower right")
    ax.grid(alpha=0.3)
    return _save(plt, fig, path)


def plot_kl_heatmap(
    kl: np.ndarray, labels: Sequence[str], path: str | os.PathLike, *, title: str = ""
) -> Path:
    """Mean KL(pi_i || pi_k) between members as an annotated heatmap (Eq. 8)."""
    plt, fig, ax = _figure()
    image = ax.imshow(kl, cmap="viridis")
    fig.colorbar(image, ax=ax, label="mean KL(row || column)")
    ax.set_xticks(range(len(labels)), labels=labels)
    ax.set_yticks(range(len(labels)), labels=labels)
    threshold = float(np.nanmax(kl)) / 2 if kl.size else 0.0
    if len(labels) <= 12:
        for i in range(kl.shape[0]):
            for k in range(kl.shape[1]):
                color = "black" if kl[i, k] > threshold else "white"
                ax.text(k, i, f"{kl[i, k]:.2g}", ha="center", va="center", color=color, fontsize=8)
    ax.set(title=title or "KL divergence between members", xlabel="member", ylabel="member")
    return _save(plt, fig, path)


@dataclass(frozen=True)
class WeightBar:
    """One bar of the selection-weights plot."""

    label: str  # the member (snapshot index)
    weight: float  # its selection weight w
    height: float  # drawn height: a chosen member of weight 0 gets a visible stub
    text: str  # printed above the bar
    chosen: bool
    zero: bool  # chosen at weight 0 (drawn hatched)


def weight_bars(
    weights: Sequence[float], labels: Sequence[str], chosen: Sequence[bool]
) -> list[WeightBar]:
    """The bars of :func:`plot_selection_weights`: every chosen member stays visible.

    The QP can put all its weight on fewer than m members; the others are chosen by rank at weight
    0 (``seerl.selection_table``). A bar of height 0 would hide them, so each gets a stub of 3 % of
    the tallest bar, hatched, labelled "0 (chosen)".
    """
    finite = [float(w) for w in weights if np.isfinite(w)]
    stub = 0.03 * max([*finite, 1e-12]) if finite else 0.03
    bars = []
    for weight, label, is_chosen in zip(weights, labels, chosen, strict=True):
        w = float(weight) if np.isfinite(weight) else 0.0
        zero = bool(is_chosen) and w <= ZERO_WEIGHT
        bars.append(
            WeightBar(
                label=str(label),
                weight=w,
                height=stub if zero else w,
                text="0 (chosen)" if zero else f"{w:.3f}",
                chosen=bool(is_chosen),
                zero=zero,
            )
        )
    return bars


def plot_selection_weights(
    weights: Sequence[float],
    labels: Sequence[str],
    chosen: Sequence[bool],
    path: str | os.PathLike,
) -> Path:
    """QP weights w per snapshot; the chosen members highlighted, weight 0 ones too (Eq. 10)."""
    plt, fig, ax = _figure()
    bars = weight_bars(weights, labels, chosen)
    drawn = ax.bar(
        [b.label for b in bars],
        [b.height for b in bars],
        color=[CHOSEN_COLOR if b.chosen else OTHER_COLOR for b in bars],
        edgecolor=[CHOSEN_COLOR if b.chosen else OTHER_COLOR for b in bars],
    )
    for patch, bar in zip(drawn, bars, strict=True):
        if bar.zero:
            patch.set_facecolor("none")
            patch.set_hatch("///")
    ax.bar_label(drawn, labels=[b.text for b in bars], fontsize=8)
    from matplotlib.patches import Patch

    handles = [
        Patch(color=CHOSEN_COLOR, label="chosen"),
        Patch(color=OTHER_COLOR, label="not chosen"),
    ]
    if any(b.zero for b in bars):
        handles.insert(
            1,
            Patch(facecolor="none", edgecolor=CHOSEN_COLOR, hatch="///",
                  label="chosen at weight 0 (filled by rank)"),
        )  # fmt: skip
    ax.legend(handles=handles)
    ax.set(xlabel="member (snapshot)", ylabel="selection weight w", title="Policy selection")
    ax.grid(axis="y", alpha=0.3)
    return _save(plt, fig, path)


def plot_evaluation(document: dict, path: str | os.PathLike) -> Path:
    """Mean ± std return per strategy and reference, from an evaluation document."""
    from clients.evaluate import plural

    rows = document["results"]
    plt, fig, ax = _figure()
    names = [r["name"] for r in rows]
    means = [r["mean_return"] for r in rows]
    stds = [r["std_return"] for r in rows]
    colors = [KIND_COLORS.get(r.get("kind", "strategy"), "tab:blue") for r in rows]
    ax.bar(names, means, yerr=stds, capsize=4, color=colors)
    ax.tick_params(axis="x", rotation=30)
    for label in ax.get_xticklabels():
        label.set_ha("right")
    env = document.get("env", {}).get("id", "")
    n = document.get("episodes")
    episodes = plural(int(n), "episode") if isinstance(n, int) else "? episodes"
    ax.set(
        ylabel="episode return (mean ± std)",
        title=f"{env}: {episodes} per bar, same seeds",
    )
    from matplotlib.patches import Patch

    present = {r.get("kind", "strategy") for r in rows}
    handles = [
        Patch(color=c, label=k.replace("_", " ")) for k, c in KIND_COLORS.items() if k in present
    ]
    ax.legend(handles=handles, loc="best")
    ax.grid(axis="y", alpha=0.3)
    return _save(plt, fig, path)


def plot_decision(decision: dict, path: str | os.PathLike) -> Path:
    """The decision's candidates: mean return with its 95 % interval over the decision episodes,
    the winner highlighted, the confirmation's means marked beside them."""
    rows = [r for r in decision.get("candidates") or [] if r.get("mean") is not None]
    if not rows:
        raise ValueError("the decision has no candidate with a mean return")
    winner = (decision.get("winner") or {}).get("name")
    plt, fig, ax = _figure()
    means = np.array([float(r["mean"]) for r in rows])
    ci = np.array([[float(v) for v in (r.get("ci95") or [r["mean"], r["mean"]])] for r in rows])
    err = np.abs(np.stack([means - ci[:, 0], ci[:, 1] - means]))
    colors = [CHOSEN_COLOR if r["name"] == winner else OTHER_COLOR for r in rows]
    x = np.arange(len(rows))
    ax.bar(x, means, yerr=err, color=colors, capsize=3)
    confirmed = {r["name"]: float(r["mean"]) for r in decision.get("confirmation") or []}
    for i, r in enumerate(rows):
        if r["name"] in confirmed:
            ax.plot([i], [confirmed[r["name"]]], marker="D", color="black", linestyle="none")
    ax.set_xticks(x, [str(r["name"]) for r in rows], rotation=30, ha="right")
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    ax.legend(
        handles=[
            Patch(color=CHOSEN_COLOR, label="served by default"),
            Patch(color=OTHER_COLOR, label="other candidates"),
            Line2D([], [], marker="D", color="black", linestyle="none", label="confirmation mean"),
        ]
    )
    ax.set(
        ylabel="return (mean, 95 % interval)",
        title=f"Decision: {decision.get('decide_episodes')} paired episodes per candidate",
    )
    ax.grid(axis="y", alpha=0.3)
    return _save(plt, fig, path)
