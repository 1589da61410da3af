"""Evaluate finished runs of a ``seerl experiment`` grid: every strategy, every member, every subset.

    .venv/bin/python experiments/evaluate_runs.py runs/e1-lunar --episodes 100 \
        --out experiments/e1/results [--subsets] [--selectors qp,qp-diverse,top-return,last-m,random]

For each run directory (one with ``done.json``) under the given roots, the run's bundle is loaded
with **all** M snapshots and these policies are stepped through the bundle's own env on the same
reset seeds (episode k of every policy resets with ``--seed + k``: paired evaluation), greedy
actions:

- ``default``: the bundle's default answer (its decision's winner; what ``POST /act`` answers
  when a request names neither strategy nor members);
- ``ensemble/<strategy>``: the m selected members under each strategy of the action kind;
- ``member/<k>``: snapshot k alone (``member/<M-1>`` is the last snapshot);
- ``weight-average/<k>``: the weight-average member, when the bundle has one;
- with ``--subsets``: ``subset/<i,j,..>/<strategy>``: every m-subset of the M snapshots under the
  subset strategies (RQ3: where each selector's choice ranks among all subsets);
- a run that took its snapshots from another (``training_from``, e.g. ``seerl-paper`` beside
  ``seerl``) copies that run's ``member/<k>`` and ``weight-average/<k>`` episodes where the
  weights are the same file (sha256), and plays only its own ensembles and default;
- with ``--selectors``: the members each selector picks on this run (the run's own sampled
  transitions; no new env samples), recorded beside the returns.

All policies are played by the project's one evaluator (``seerl.episodes.play``): one fused
forward of the members per step over every live episode, so evaluating 20 policies costs little
more than evaluating one, and vote ties draw from each episode's own request seeds. The JSON
keeps the selection's diagnostics (B, E, T_err, error and match rates, the QP's w, measured
returns) and the decision record, so every claim about them can be checked from the repo. One JSON per run is
written to ``--out`` (``<run>.json``); ``experiments/summarize.py`` turns them into tables.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from seerl.atomic import write_text_atomic  # noqa: E402
from seerl.bundle import load_bundle  # noqa: E402
from seerl.episodes import Candidate, play  # noqa: E402
from seerl.served import ServedEnsemble  # noqa: E402

# Manifest / selection.json entries every per-run JSON keeps, so a claim about the selection
# (L ~ 0, which snapshot the QP weighted, how the decision chose) can be checked from the repo.
SELECTION_KEYS = (
    "selector", "chosen", "weights", "w", "w_diverse", "B", "E", "kl_mean", "t_err", "epsilon",
    "error_rate", "match_rate", "match_rate_overall", "error_median_abs", "pi_loss_median_abs",
    "v_loss_median_abs", "returns", "measured_returns", "objective", "n_states",
)  # fmt: skip


def _candidates(served: ServedEnsemble, subsets: bool, subset_strategies: list[str]):
    """(main candidates, subset candidates) by label; see the module docstring."""
    records = served.bundle.members
    snapshots = [int(r["index"]) for r in records if r.get("kind", "snapshot") == "snapshot"]
    selected = tuple(int(r["index"]) for r in records if r.get("selected"))
    strategies = list(served.strategies)
    single = strategies[0]
    main = [Candidate("default", None, None, "default")]
    main += [Candidate(f"ensemble/{s}", s, selected, "strategy") for s in strategies]
    main += [Candidate(f"member/{k}", single, (k,), "snapshot") for k in snapshots]
    main += [
        Candidate(f"weight-average/{int(r['index'])}", single, (int(r["index"]),), "weight-average")
        for r in records
        if r.get("kind") == "weight-average"
    ]
    extra = []
    m = len(selected)
    if subsets and 1 < m < len(snapshots):
        for combo in itertools.combinations(snapshots, m):
            name = ",".join(str(k) for k in combo)
            extra += [
                Candidate(f"subset/{name}/{s}", s, combo, "strategy") for s in subset_strategies
            ]
    return main, extra


def evaluate_policies(
    bundle_dir: Path,
    *,
    episodes: int,
    seed: int,
    subsets: bool,
    subset_strategies: list[str] | None,
    subset_episodes: int | None = None,
    max_live: int = 512,
    max_episode_steps: int | None = None,
    extra: list[Candidate] | None = None,
    known: dict[str, dict] | None = None,
) -> dict:
    """Returns {label: [return per episode]} plus what was evaluated; see the module docstring.

    Played by the project's one evaluator (``seerl.episodes.play``) on a ServedEnsemble of all
    the bundle's members: ``default`` is exactly what ``POST /act`` answers with no strategy and
    no members; ``extra`` adds candidates (e.g. a selector's pick); ``known`` gives, by label,
    the episodes of candidates already played on these seeds (``{"returns", "lengths",
    "env_steps"}``), which are copied instead of played again.
    """
    served = ServedEnsemble.from_bundle(load_bundle(bundle_dir, members="all"))
    sub = subset_strategies or list(served.strategies)[:1]
    main, subset_candidates = _candidates(served, subsets, sub)
    main += extra or []
    known = known or {}
    main = [c for c in main if c.name not in known]
    env = served.bundle.manifest["env"]
    seeds = [seed + k for k in range(episodes)]
    n_sub = episodes if subset_episodes is None else min(subset_episodes, episodes)
    played = play(served, env, main, seeds, max_episode_steps=max_episode_steps, in_flight=max_live)
    if subset_candidates:
        played += play(
            served, env, subset_candidates, seeds[:n_sub], max_episode_steps=max_episode_steps,
            in_flight=max_live,
        )  # fmt: skip
    returns = {p.candidate.name: p.returns for p in played}
    lengths = {p.candidate.name: p.lengths for p in played}
    steps = {p.candidate.name: p.env_steps for p in played}
    for label, episodes_of in known.items():
        returns[label], lengths[label] = episodes_of["returns"], episodes_of["lengths"]
        steps[label] = episodes_of["env_steps"]
    indices = list(served.member_indices)
    records = served.bundle.members
    return {
        "bundle": str(bundle_dir),
        "bundle_id": served.id,
        "kind": served.kind,
        "members": indices,
        "selected": [int(r["index"]) for r in records if r.get("selected")],
        "weights": [float(w) for w in served.weights],
        "last_member": max(
            int(r["index"]) for r in records if r.get("kind", "snapshot") == "snapshot"
        ),
        "default": {"strategy": played[0].strategy, "members": played[0].members},
        "reused": sorted(known),
        "episodes": episodes,
        "subset_episodes": n_sub,
        "seed": seed,
        "env_steps": sum(p.env_steps for p in played),  # those played here, not the reused
        "env_steps_per_policy": steps,
        "returns": returns,
        "lengths": lengths,
        "mean": {k: float(np.mean(v)) for k, v in returns.items()},
    }


def shared_episodes(run_dir: Path, out: Path, *, episodes: int, seed: int) -> tuple[str, dict]:
    """For a run that took its snapshots from another (a grid's ``training_from``), that run's
    already evaluated single policies on the same seeds: ``(source, {label: episodes})``.

    A label is reused only when the two bundles hold the same weights for it (the manifests'
    sha256 of the member file), so what is copied is exactly the policy that would be played.
    """
    source = json.loads((run_dir / "done.json").read_text()).get("training_from")
    if not source or not (out / f"{source}.json").is_file():
        return "", {}
    doc = json.loads((out / f"{source}.json").read_text())
    source_manifest = run_dir.parent / source / "bundle" / "manifest.json"
    if (doc["episodes"], doc["seed"]) != (episodes, seed) or not source_manifest.is_file():
        return "", {}
    theirs = json.loads(source_manifest.read_text())["files"]
    ours = json.loads((run_dir / "bundle" / "manifest.json").read_text())["files"]
    known = {}
    for label in doc["returns"]:
        kind, _, index = label.partition("/")
        name = f"policies/member-{index}.safetensors"
        if kind in ("member", "weight-average") and name in ours and ours[name] == theirs.get(name):
            known[label] = {
                "returns": doc["returns"][label],
                "lengths": doc["lengths"][label],
                "env_steps": doc["env_steps_per_policy"][label],
            }
    return source, known


def selector_choices(run_dir: Path, selectors: list[str]) -> dict:
    """The members each selector picks on the run (its own transitions), and the QP diagnostics."""
    from trainer.selection.select import run_selection

    out = {}
    for name in selectors:
        result, _, _ = run_selection(run_dir, selector=name, progress=False)
        doc = result.to_json()
        out[name] = {"chosen": doc["chosen"], "weights": doc["weights"]}
        out.setdefault("_kl_mean", doc["kl_mean"])
    return out


def find_runs(roots: list[Path]) -> list[Path]:
    runs = []
    for root in roots:
        if (root / "done.json").is_file():
            runs.append(root)
        else:
            runs += sorted(p.parent for p in root.glob("*/done.json"))
    return runs


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("roots", nargs="+", type=Path, help="run directories or grid --out dirs")
    parser.add_argument("--out", type=Path, required=True, help="directory for <run>.json")
    parser.add_argument("--episodes", type=int, default=100, help="episodes per policy (100)")
    parser.add_argument("--seed", type=int, default=50_000, help="first reset seed (50000)")
    parser.add_argument("--subsets", action="store_true", help="also every m-subset (RQ3)")
    parser.add_argument(
        "--subset-strategies", default=None, help="strategies for subsets (default: the first)"
    )
    parser.add_argument(
        "--subset-episodes", type=int, default=None, help="episodes per subset (the first N)"
    )
    parser.add_argument(
        "--selectors", default="", help="comma list of selectors to record (qp,qp-diverse,...)"
    )
    parser.add_argument("--max-episode-steps", type=int, default=None, help="cap per episode")
    parser.add_argument("--force", action="store_true", help="re-evaluate runs already written")
    parser.add_argument(
        "--reselect",
        action="store_true",
        help="only recompute the --selectors picks of runs already evaluated (no env steps)",
    )
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    runs = find_runs(args.roots)
    # a run that took its snapshots from another goes after it, to reuse its members' episodes
    runs.sort(key=lambda r: bool(json.loads((r / "done.json").read_text()).get("training_from")))
    if not runs:
        parser.error(f"no finished run (done.json) under {[str(r) for r in args.roots]}")
    for run_dir in runs:
        target = args.out / f"{run_dir.name}.json"
        if target.is_file() and args.reselect:
            doc = json.loads(target.read_text())
            if args.selectors and len(doc["members"]) > 1:
                doc["selectors"] = selector_choices(run_dir, args.selectors.split(","))
                write_text_atomic(target, json.dumps(doc, indent=1) + "\n")
                picks = {k: v["chosen"] for k, v in doc["selectors"].items() if k[0] != "_"}
                print(f"{run_dir.name}: reselected {picks}", flush=True)
            continue
        if target.is_file() and not args.force:
            print(f"{run_dir.name}: already evaluated ({target})", flush=True)
            continue
        start = time.monotonic()
        done = json.loads((run_dir / "done.json").read_text())
        source, known = shared_episodes(run_dir, args.out, episodes=args.episodes, seed=args.seed)
        doc = evaluate_policies(
            run_dir / "bundle",
            episodes=args.episodes,
            seed=args.seed,
            subsets=args.subsets,
            subset_strategies=args.subset_strategies.split(",") if args.subset_strategies else None,
            subset_episodes=args.subset_episodes,
            max_episode_steps=args.max_episode_steps,
            known=known,
        )
        doc["run"] = run_dir.name
        doc["reused_from"] = source or None  # the run whose single policies' episodes were copied
        doc["spec"] = done["spec"]
        doc["train_seconds"] = done.get("seconds")
        doc["training_from"] = done.get("training_from")
        selection = json.loads((run_dir / "bundle" / "selection.json").read_text())
        doc["selection"] = {k: selection.get(k) for k in SELECTION_KEYS}
        doc["kl_mean"] = selection.get("kl_mean")
        doc["decision"] = selection.get("decision")
        if args.selectors and len(doc["members"]) > 1:  # a single policy has nothing to select
            doc["selectors"] = selector_choices(run_dir, args.selectors.split(","))
        doc["eval_seconds"] = time.monotonic() - start
        write_text_atomic(target, json.dumps(doc, indent=1) + "\n")
        best = max((v, k) for k, v in doc["mean"].items() if k.startswith("member/"))
        ens = {k: round(v, 1) for k, v in doc["mean"].items() if k.startswith("ensemble/")}
        print(
            f"{run_dir.name}: {ens} best {best[1]} {best[0]:.1f} "
            f"({doc['env_steps']} env steps, {doc['eval_seconds']:.0f} s)",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
