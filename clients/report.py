"""``seerl report RUN_DIR --out DIR``: PNG plots of a training run and a markdown page linking them.

Reads the run directory through ``seerl.rundir.RunDir`` (``progress.csv``, ``config.json``,
``snapshots/cycle-*/snapshot.json``, ``bundle/selection.json`` and ``bundle/manifest.json``, by their
exact keys) and an
evaluation JSON of ``seerl evaluate`` when one is there. Any missing piece skips only the plots
that need it, and the page says which and why.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from clients import plots
from seerl.lr_schedule import LrSchedule
from seerl.rundir import RunDir, measured_return, read_json
from seerl.selection_table import format_selection_table

STEP_COL, LR_COL, RETURN_COL = "time/total_timesteps", "train/learning_rate", "rollout/ep_rew_mean"
EVAL_NAMES = ("eval.json", "evaluation.json")
PLOTS = {  # file -> what it shows (the markdown caption)
    "lr_schedule.png": "Learning rate against env step; dashed lines mark the snapshots (Eq. 1).",
    "training_curve.png": "Mean training return; dashed lines are cycle ends, dots the snapshots.",
    "kl_heatmap.png": "Mean KL divergence between members over the sampled states (Eq. 8).",
    "selection_weights.png": (
        "QP selection weights per snapshot; chosen members in orange, hatched where chosen at "
        "weight 0 (filled by rank: weighted_average ignores them, every other strategy uses them)."
    ),
    "decision.png": (
        "The decision: each candidate's mean return over the paired decision episodes with its "
        "95 % interval; the one served by default in orange, confirmation means as diamonds."
    ),
    "evaluation.png": "Evaluation return per strategy and reference (mean ± std, same seeds).",
}


@dataclass
class RunData:
    """What a run directory holds, each piece None when absent."""

    path: Path
    progress: dict[str, np.ndarray] | None = None
    config: dict | None = None
    snapshots: list[dict] = field(default_factory=list)
    selection: dict | None = None
    manifest: dict | None = None
    evaluation: dict | None = None


@dataclass
class ReportResult:
    out: Path
    plots: dict[str, Path]  # file name -> written path
    skipped: dict[str, str]  # file name -> why it was not drawn
    markdown: Path


def load_run(run_dir: str | Path, eval_path: str | Path | None = None) -> RunData:
    run = RunDir(run_dir)
    evaluation = None
    if eval_path is not None:
        evaluation = read_json(Path(eval_path))
        if evaluation is None:
            raise FileNotFoundError(f"evaluation JSON {eval_path} does not exist")
    else:
        for name in EVAL_NAMES:
            if (evaluation := read_json(run.path / name)) is not None:
                break
    return RunData(
        path=run.path,
        progress=run.progress,
        config=run.config,
        snapshots=run.snapshots,
        selection=run.selection,
        manifest=run.manifest,
        evaluation=evaluation,
    )


def _column(run: RunData, col: str) -> tuple[np.ndarray, np.ndarray] | None:
    if run.progress is None or col not in run.progress or STEP_COL not in run.progress:
        return None
    steps, values = run.progress[STEP_COL], run.progress[col]
    keep = np.isfinite(steps) & np.isfinite(values)
    return (steps[keep], values[keep]) if keep.any() else None


def _snapshot_steps(run: RunData) -> list[float]:
    return [float(s["step"]) for s in run.snapshots if s.get("step") is not None]


def _eq1_schedule(run: RunData) -> tuple[np.ndarray, np.ndarray] | None:
    """Eq. 1 from config.json's timesteps (T), cycles (M) and alpha0 (alpha0), when all are set."""
    config = run.config or {}
    total, cycles, alpha0 = (config.get(k) for k in ("timesteps", "cycles", "alpha0"))
    if not (
        isinstance(total, int | float)
        and isinstance(cycles, int | float)
        and isinstance(alpha0, int | float)
        and min(total, cycles, alpha0) > 0
    ):
        return None
    try:
        schedule = LrSchedule("cyclic_cosine", float(alpha0), int(total), int(cycles))
    except ValueError:
        return None
    t, lr = zip(*schedule.curve(), strict=True)
    return np.asarray(t, dtype=np.float64), np.asarray(lr, dtype=np.float64)


def _lr_plot(run: RunData, path: Path) -> Path:
    logged, schedule = _column(run, LR_COL), _eq1_schedule(run)
    marks = _snapshot_steps(run)
    if logged is not None:
        return plots.plot_lr_schedule(*logged, path, snapshot_steps=marks, schedule=schedule)
    if schedule is None:
        raise LookupError(
            f"no {LR_COL!r} in progress.csv and no timesteps/cycles/alpha0 in config.json"
        )
    return plots.plot_lr_schedule(*schedule, path, snapshot_steps=marks, source="Eq. 1")


def _training_plot(run: RunData, path: Path) -> Path:
    curve = _column(run, RETURN_COL)
    if curve is None:
        raise LookupError(f"no {RETURN_COL!r} column in progress.csv")
    marks = [
        (float(s["step"]), float(s["train_return"]))
        for s in run.snapshots
        if s.get("step") is not None and isinstance(s.get("train_return"), int | float)
    ]
    return plots.plot_training_curve(
        *curve, path, cycle_steps=_snapshot_steps(run), snapshot_returns=marks
    )


def _floats(values: Any) -> np.ndarray:
    """A JSON array (nested lists, ``null`` for non-finite values) as float64 with NaN."""
    return np.array(values, dtype=object).astype(np.float64)  # None -> nan


def _member_labels(run: RunData, n: int) -> list[str]:
    records = (run.manifest or {}).get("members") or run.snapshots
    if len(records) == n:
        return [str(r.get("index", i)) for i, r in enumerate(records)]
    return [str(i) for i in range(n)]


def _kl_plot(run: RunData, path: Path) -> Path:
    kl = (run.selection or {}).get("kl_mean")
    if kl is None:
        raise LookupError("no mean KL matrix in bundle/selection.json")
    matrix = _floats(kl)
    if matrix.ndim != 2 or matrix.shape[0] != matrix.shape[1]:
        raise LookupError(f"the KL matrix in selection.json is not square: {matrix.shape}")
    return plots.plot_kl_heatmap(matrix, _member_labels(run, matrix.shape[0]), path)


def _weights_plot(run: RunData, path: Path) -> Path:
    weights = (run.selection or {}).get("w")
    chosen_idx = (run.selection or {}).get("chosen")
    members = (run.manifest or {}).get("members") or []
    if weights is None and members:
        weights = [float(m.get("weight", 0.0)) for m in members]
        chosen_idx = [int(m["index"]) for m in members if m.get("selected")]
    if weights is None:
        raise LookupError("no selection weights in bundle/selection.json or the manifest")
    labels = _member_labels(run, len(weights))
    chosen = {int(k) for k in chosen_idx or []}
    flags = [int(label) in chosen if label.isdigit() else False for label in labels]
    return plots.plot_selection_weights(_floats(weights).tolist(), labels, flags, path)


def _decision_plot(run: RunData, path: Path) -> Path:
    decision = (run.selection or {}).get("decision") or (run.manifest or {}).get("decision")
    if not decision:
        raise LookupError("the bundle has no decision (written with --decide-episodes 0)")
    return plots.plot_decision(decision, path)


def _eval_plot(run: RunData, path: Path) -> Path:
    if not run.evaluation or not run.evaluation.get("results"):
        raise LookupError(
            f"no evaluation JSON ({' or '.join(EVAL_NAMES)} in the run dir, or --eval PATH)"
        )
    return plots.plot_evaluation(run.evaluation, path)


BUILDERS: dict[str, Callable[[RunData, Path], Path]] = {
    "lr_schedule.png": _lr_plot,
    "training_curve.png": _training_plot,
    "kl_heatmap.png": _kl_plot,
    "selection_weights.png": _weights_plot,
    "decision.png": _decision_plot,
    "evaluation.png": _eval_plot,
}


def _summary_lines(run: RunData) -> list[str]:
    lines = []
    manifest = run.manifest or {}
    env = (run.config or {}).get("env_id") or (manifest.get("env") or {}).get("id")
    algo = (run.config or {}).get("algo") or (manifest.get("algorithm") or {}).get("name")
    if env or algo:
        lines.append(f"- run: {algo or '?'} on {env or '?'}")
    if run.snapshots:
        lines.append(f"- snapshots: {len(run.snapshots)} (one per cycle)")
        lines.append("")
        lines.append("| snapshot | cycle | env step | train return | measured return |")
        lines.append("|---:|---:|---:|---:|---:|")
        for s in run.snapshots:
            ret, measured = s.get("train_return"), measured_return(s)
            ret_text = f"{ret:.2f}" if isinstance(ret, int | float) else "?"
            measured_text = "?" if measured is None else f"{measured:.2f}"
            lines.append(
                f"| {s.get('index', '?')} | {s.get('cycle', '?')} | {s.get('step', '?')} "
                f"| {ret_text} | {measured_text} |"
            )
        lines.append("")
    chosen = (run.selection or {}).get("chosen")
    if chosen is not None:
        lines.append(f"- selected members: {list(chosen)}")
    if run.manifest and run.manifest.get("members"):
        lines += ["", "```", format_selection_table(run.manifest), "```"]
    if run.evaluation and run.evaluation.get("results"):
        lines += [
            "",
            "| evaluation | return (mean ± std) | worst | length | agreement |",
            "|---|---:|---:|---:|---:|",
        ]
        for r in run.evaluation["results"]:
            lines.append(
                f"| {r['name']} | {r['mean_return']:.2f} ± {r['std_return']:.2f} "
                f"| {min(r['returns']):.2f} | {r['mean_length']:.1f} | {r['mean_agreement']:.3f} |"
            )
    return lines


def write_report(
    run_dir: str | Path, out_dir: str | Path, *, eval_path: str | Path | None = None
) -> ReportResult:
    """Draw every plot the run's files allow, and ``report.md`` linking them."""
    run = load_run(run_dir, eval_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}
    skipped: dict[str, str] = {}
    for name, build in BUILDERS.items():
        try:
            written[name] = build(run, out / name)
        except LookupError as exc:
            skipped[name] = str(exc)
    lines = [f"# SEERL run report: {run.path.name}", "", f"Run directory: `{run.path}`", ""]
    lines += _summary_lines(run)
    for name, caption in PLOTS.items():
        if name in written:
            lines += ["", f"## {name.removesuffix('.png').replace('_', ' ')}", "", caption, ""]
            lines.append(f"![{name}]({name})")
    if skipped:
        lines += ["", "## Skipped", ""]
        lines += [f"- {name}: {why}" for name, why in skipped.items()]
    markdown = out / "report.md"
    markdown.write_text("\n".join(lines) + "\n")
    return ReportResult(out=out, plots=written, skipped=skipped, markdown=markdown)
