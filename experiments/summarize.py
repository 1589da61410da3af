"""Tables and figures from ``experiments/evaluate_runs.py`` results.

    .venv/bin/python experiments/summarize.py experiments/e1/results --out experiments/e1

Writes ``summary.json``, ``summary.md`` and figures into ``--out``:

- returns: per (env, algo, method) and policy (each ensemble strategy, the best single member of
  each run, the last snapshot), the mean over seeds of each run's mean episode return, the sample
  standard deviation over seeds and a 95 % t-interval of the mean over seeds;
- diversity: the mean off-diagonal KL between a run's M snapshots (its selection.json, over the
  run's own sampled states), per method, and a heatmap per method (``kl.png``);
- selection (runs evaluated with ``--subsets --selectors``): where each selector's m members rank
  among all m-subsets of the M snapshots (1 = the best subset), per subset strategy.

"Best member" picks the best snapshot on the evaluation episodes themselves: an oracle no deployed
method has, reported as the bar the ensemble is measured against.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
from pathlib import Path

import numpy as np

from seerl.atomic import write_text_atomic


def t_interval(values: list[float]) -> tuple[float, float] | None:
    """95 % t-interval of the mean of ``values`` (None with fewer than two)."""
    from scipy import stats

    if len(values) < 2:
        return None
    mean, sem = statistics.fmean(values), statistics.stdev(values) / math.sqrt(len(values))
    half = float(stats.t.ppf(0.975, len(values) - 1)) * sem
    return mean - half, mean + half


def stats_row(values: list[float]) -> dict:
    ci = t_interval(values)
    return {
        "n": len(values),
        "mean": statistics.fmean(values),
        "std": statistics.stdev(values) if len(values) > 1 else 0.0,
        "ci95": list(ci) if ci else None,
        "per_seed": values,
    }


def load_results(roots: list[Path]) -> list[dict]:
    docs = []
    for root in roots:
        files = [root] if root.is_file() else sorted(root.glob("*.json"))
        docs += [json.loads(f.read_text()) for f in files if not f.name.startswith("summary")]
    return docs


def group_key(doc: dict) -> tuple[str, str, str]:
    s = doc["spec"]
    return s["env_id"], s["algo"], s["method"]


def policy_values(doc: dict) -> dict[str, float]:
    """Per-run numbers: each ensemble strategy, the best member, the last snapshot."""
    mean = doc["mean"]
    members = {k: v for k, v in mean.items() if k.startswith("member/")}
    out = {k: v for k, v in mean.items() if k.startswith("ensemble/")}
    if len(members) > 1:
        out["best member"] = max(members.values())
        out["last snapshot"] = mean[f"member/{doc['last_member']}"]
    else:
        out = {"single policy": next(iter(members.values()))}
    return out


def off_diagonal_mean(matrix: list[list[float | None]] | None) -> float | None:
    if not matrix:
        return None
    kl = np.asarray(matrix, dtype=np.float64)
    mask = ~np.eye(len(kl), dtype=bool) & np.isfinite(kl)
    return float(kl[mask].mean()) if mask.any() else None


def subset_ranks(doc: dict) -> dict[str, dict[str, int]]:
    """{subset strategy: {selector: rank of its choice among all subsets (1 = best)}}."""
    selectors = {k: v for k, v in doc.get("selectors", {}).items() if not k.startswith("_")}
    subsets: dict[str, dict[tuple[int, ...], float]] = {}
    for label, value in doc["mean"].items():
        if label.startswith("subset/"):
            _, members, strategy = label.split("/")
            key = tuple(int(i) for i in members.split(","))
            subsets.setdefault(strategy, {})[key] = value
    ranks: dict[str, dict[str, int]] = {}
    for strategy, table in subsets.items():
        ordered = sorted(table.values(), reverse=True)
        for name, choice in selectors.items():
            key = tuple(sorted(choice["chosen"]))
            if key in table:  # rank = 1 + subsets strictly better (ties share the best rank)
                ranks.setdefault(strategy, {})[name] = 1 + sum(v > table[key] for v in ordered)
        ranks.setdefault(strategy, {})["_count"] = len(table)
    return ranks


def summarize(docs: list[dict]) -> dict:
    groups: dict[tuple[str, str, str], list[dict]] = {}
    for doc in docs:
        groups.setdefault(group_key(doc), []).append(doc)
    returns, diversity, selection = [], [], []
    for (env, algo, method), runs in sorted(groups.items()):
        runs.sort(key=lambda d: d["spec"]["seed"])
        seeds = [d["spec"]["seed"] for d in runs]
        per_policy: dict[str, list[float]] = {}
        for d in runs:
            for label, value in policy_values(d).items():
                per_policy.setdefault(label, []).append(value)
        for label, values in per_policy.items():
            returns.append(
                {"env": env, "algo": algo, "method": method, "policy": label, "seeds": seeds}
                | stats_row(values)
            )
        kls = [off_diagonal_mean(d.get("kl_mean")) for d in runs]
        kls = [k for k in kls if k is not None]
        if kls and len(runs[0]["members"]) > 1:
            diversity.append(
                {"env": env, "algo": algo, "method": method, "seeds": seeds} | stats_row(kls)
            )
        ranked = [subset_ranks(d) for d in runs if d.get("selectors")]
        for strategy in sorted({s for r in ranked for s in r}):
            names = sorted({n for r in ranked for n in r.get(strategy, {}) if n != "_count"})
            for name in names:
                values = [r[strategy][name] for r in ranked if name in r.get(strategy, {})]
                count = ranked[0][strategy]["_count"]
                selection.append(
                    {
                        "env": env,
                        "algo": algo,
                        "method": method,
                        "strategy": strategy,
                        "selector": name,
                        "subsets": count,
                        "ranks": values,
                        "mean_rank": statistics.fmean(values),
                    }
                )
    return {"returns": returns, "diversity": diversity, "selection": selection, "runs": len(docs)}


def _ci(row: dict) -> str:
    return "—" if row["ci95"] is None else f"[{row['ci95'][0]:.1f}, {row['ci95'][1]:.1f}]"


def markdown(summary: dict) -> str:
    lines = [
        "## Returns (mean over seeds of each run's mean episode return)",
        "",
        "| env | algo | method | policy | seeds | mean ± std | 95 % CI | per seed |",
        "|---|---|---|---|---:|---:|---:|---|",
    ]
    for r in summary["returns"]:
        per_seed = ", ".join(f"{v:.1f}" for v in r["per_seed"])
        lines.append(
            f"| {r['env']} | {r['algo']} | {r['method']} | {r['policy']} | {r['n']} | "
            f"{r['mean']:.1f} ± {r['std']:.1f} | {_ci(r)} | {per_seed} |"
        )
    if summary["diversity"]:
        lines += [
            "",
            "## Diversity: mean off-diagonal KL between the M snapshots",
            "",
            "| env | algo | method | seeds | mean ± std | per seed |",
            "|---|---|---|---:|---:|---|",
        ]
        for r in summary["diversity"]:
            per_seed = ", ".join(f"{v:.3g}" for v in r["per_seed"])
            lines.append(
                f"| {r['env']} | {r['algo']} | {r['method']} | {r['n']} | "
                f"{r['mean']:.3g} ± {r['std']:.3g} | {per_seed} |"
            )
    if summary["selection"]:
        lines += [
            "",
            "## Selection: rank of each selector's m members among all m-subsets (1 = best)",
            "",
            "| env | algo | method | subset strategy | selector | subsets | mean rank | per seed |",
            "|---|---|---|---|---|---:|---:|---|",
        ]
        for r in summary["selection"]:
            lines.append(
                f"| {r['env']} | {r['algo']} | {r['method']} | {r['strategy']} | {r['selector']} "
                f"| {r['subsets']} | {r['mean_rank']:.1f} | {', '.join(map(str, r['ranks']))} |"
            )
    return "\n".join(lines) + "\n"


def plot_returns(summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = summary["returns"]
    envs = sorted({r["env"] for r in rows})
    methods = sorted({r["method"] for r in rows})
    per_env = [[r for r in rows if r["env"] == env] for env in envs]  # one panel per env
    widths = [max(3.0, 0.45 * len(p)) for p in per_env]
    fig, axes = plt.subplots(
        1, len(envs), figsize=(sum(widths) + 1, 4.5), squeeze=False,
        gridspec_kw={"width_ratios": widths},
    )  # fmt: skip
    for ax, env, panel in zip(axes[0], envs, per_env, strict=True):
        labels = [f"{r['method']}\n{r['policy'].replace('ensemble/', '')}" for r in panel]
        means = [r["mean"] for r in panel]
        err = [
            [r["mean"] - r["ci95"][0] if r["ci95"] else 0 for r in panel],
            [r["ci95"][1] - r["mean"] if r["ci95"] else 0 for r in panel],
        ]
        colors = [f"C{methods.index(r['method'])}" for r in panel]
        ax.bar(range(len(panel)), means, yerr=err, color=colors, capsize=3)
        for i, r in enumerate(panel):
            ax.scatter([i] * r["n"], r["per_seed"], color="k", s=8, zorder=3)
        ax.set_xticks(range(len(panel)), labels, rotation=90, fontsize=7)
        ax.set_title(env)
    axes[0][0].set_ylabel("return (95 % CI; dots: seeds)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_kl(docs: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    firsts: dict[str, dict] = {}  # the first seed of each (env, method) with snapshots
    envs = {d["spec"]["env_id"] for d in docs}
    for d in sorted(docs, key=lambda d: d["spec"]["seed"]):
        method = d["spec"]["method"]
        key = method if len(envs) == 1 else f"{d['spec']['env_id']} {method}"
        if d.get("kl_mean") and len(d["members"]) > 1 and key not in firsts:
            firsts[key] = d
    if not firsts:
        return
    mats = {k: np.asarray(d["kl_mean"], dtype=float) for k, d in firsts.items()}
    vmax = max(float(np.nanmax(m)) for m in mats.values())
    fig, axes = plt.subplots(1, len(mats), figsize=(3.2 * len(mats), 3), squeeze=False)
    for ax, (method, mat) in zip(axes[0], sorted(mats.items()), strict=True):
        im = ax.imshow(mat, vmin=0, vmax=vmax, cmap="viridis")
        ax.set_title(f"{method} (seed {firsts[method]['spec']['seed']})")
        ax.set_xlabel("k")
        ax.set_ylabel("i")
    fig.colorbar(im, ax=axes[0].tolist(), label="mean KL(π_i || π_k)")
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", nargs="+", type=Path, help="evaluate_runs.py --out dirs")
    parser.add_argument("--out", type=Path, required=True, help="where summary.* and plots go")
    args = parser.parse_args(argv)
    docs = load_results(args.results)
    if not docs:
        parser.error("no results found")
    summary = summarize(docs)
    args.out.mkdir(parents=True, exist_ok=True)
    for name, text in (
        ("summary.json", json.dumps(summary, indent=1) + "\n"),
        ("summary.md", markdown(summary)),
    ):
        write_text_atomic(args.out / name, text)
    plot_returns(summary, args.out / "returns.png")
    plot_kl(docs, args.out / "kl.png")
    print(markdown(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
