"""``seerl experiment``: a grid's runs one after another or as Ray tasks, then the summary.

The grid file, its runs and one run's work (train, select, evaluate, ``done.json``) are in
:mod:`trainer.experiments.grid`; this module schedules them, writes ``summary.json`` / ``summary.md``
and holds the command line.
"""

from __future__ import annotations

import logging
import os
import statistics
from pathlib import Path

from seerl.atomic import write_json_atomic
from trainer.experiments.grid import (
    SUMMARY,
    Grid,
    RunSpec,
    check_grid,
    read_done,
    run_one,
)


def _run_local(pending: list[tuple[RunSpec, Path]], report) -> list[dict]:
    failures = []
    for spec, run_dir in pending:
        try:
            report(run_one(spec, str(run_dir)))
        except Exception as exc:  # one bad run must not lose the others' results
            failures.append({"run": spec.name, "error": f"{type(exc).__name__}: {exc}"})
            report(None, failures[-1])
    return failures


def _run_on_ray(
    pending: list[tuple[RunSpec, Path]], report, *, address: str | None, num_cpus: int | None
) -> list[dict]:
    try:
        import ray
    except ImportError:
        raise ValueError("--ray needs Ray: pip install 'seerl[ray]'") from None
    started = not ray.is_initialized()
    if started:
        if address:
            ray.init(address=address, logging_level=logging.WARNING)
        else:
            ray.init(num_cpus=num_cpus, include_dashboard=False, logging_level=logging.WARNING)
    # One CPU per run (Ray then sets OMP/torch threads to 1); a failed run is reported, not retried.
    task = ray.remote(num_cpus=1, max_retries=0)(run_one)
    refs = {task.remote(spec, str(run_dir)): spec for spec, run_dir in pending}
    failures = []
    try:
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            spec = refs.pop(ready[0])
            try:
                report(ray.get(ready[0]))
            except Exception as exc:  # ray.exceptions.RayTaskError wraps the run's own error
                cause = getattr(exc, "cause", None) or exc
                failures.append({"run": spec.name, "error": f"{type(cause).__name__}: {cause}"})
                report(None, failures[-1])
    finally:
        if started:
            ray.shutdown()
    return failures


def summarize(results: list[dict]) -> list[dict]:
    """Rows per (env, algo, method): mean ± sample std over seeds of the runs' mean returns."""
    groups: dict[tuple[str, str, str], list[dict]] = {}
    for r in results:
        s = r["spec"]
        groups.setdefault((s["env_id"], s["algo"], s["method"]), []).append(r)
    rows = []
    for (env, algo, method), runs in sorted(groups.items()):
        means = [r["mean_return"] for r in sorted(runs, key=lambda r: r["spec"]["seed"])]
        rows.append(
            {
                "env": env,
                "algo": algo,
                "method": method,
                "seeds": sorted(r["spec"]["seed"] for r in runs),
                "mean_return": statistics.fmean(means),
                "std_return": statistics.stdev(means) if len(means) > 1 else 0.0,
                "per_seed": means,
                "episodes": runs[0]["spec"]["episodes"],
            }
        )
    return rows


def markdown_table(rows: list[dict]) -> str:
    lines = [
        "| env | algo | method | seeds | eval return (mean ± std over seeds) |",
        "|---|---|---|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['env']} | {r['algo']} | {r['method']} | {len(r['seeds'])} | "
            f"{r['mean_return']:.1f} ± {r['std_return']:.1f} |"
        )
    return "\n".join(lines)


def run_grid(
    grid: Grid,
    out: str | os.PathLike,
    *,
    use_ray: bool = False,
    address: str | None = None,
    num_cpus: int | None = None,
) -> dict:
    """Run every unfinished run of ``grid`` under ``out``, then write the summary; returns it."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    check_grid(grid)
    cells = [(spec, out / spec.name) for spec in grid.runs]
    finished = {spec.name: read_done(d) for spec, d in cells}
    skipped = [name for name, done in finished.items() if done is not None]
    pending = [(spec, d) for spec, d in cells if finished[spec.name] is None]
    where = "as Ray tasks" if use_ray else "one after another"
    print(
        f"grid {grid.source}: {len(cells)} runs, {len(skipped)} already done, "
        f"{len(pending)} to run {where} -> {out}",
        flush=True,
    )
    count = len(skipped)

    def report(result: dict | None, failure: dict | None = None) -> None:
        nonlocal count
        count += 1
        if result is not None:
            finished[result["run"]] = result
            print(
                f"[{count}/{len(cells)}] {result['run']}: return {result['mean_return']:.1f} "
                f"({result['seconds']:.0f} s)",
                flush=True,
            )
        else:
            assert failure is not None  # a run reports its result or its failure
            print(f"[{count}/{len(cells)}] {failure['run']}: FAILED {failure['error']}", flush=True)

    if pending:
        if use_ray:
            failures = _run_on_ray(pending, report, address=address, num_cpus=num_cpus)
        else:
            failures = _run_local(pending, report)
    else:
        failures = []
    results = [r for spec, _ in cells if (r := finished[spec.name]) is not None]
    rows = summarize(results)
    summary = {
        "grid": grid.source,
        "runs": len(cells),
        "skipped": skipped,
        "failed": failures,
        "rows": rows,
        "results": results,
    }
    write_json_atomic(out / f"{SUMMARY}.json", summary, allow_nan=True)
    table = markdown_table(rows)
    (out / f"{SUMMARY}.md").write_text(f"# {grid.source}\n\n{table}\n")
    print(table, flush=True)
    return summary
