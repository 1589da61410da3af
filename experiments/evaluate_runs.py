"""Evaluate finished runs of a ``seerl experiment`` grid: every strategy, every member, every subset.

    .venv/bin/python experiments/evaluate_runs.py runs/e1-lunar --episodes 100 \
        --out experiments/e1/results [--subsets] [--selectors qp,qp-diverse,top-return,last-m,random]

For each run directory (one with ``done.json``) under the given roots, the run's bundle is loaded
with **all** M snapshots and these policies are stepped through the bundle's own env on the same
reset seeds (episode k of every policy resets with ``--seed + k``: paired evaluation), greedy
actions:

- ``ensemble/<strategy>``: the m selected members under each strategy of the action kind;
- ``member/<k>``: snapshot k alone (``member/<M-1>`` is the last snapshot);
- with ``--subsets``: ``subset/<i,j,..>/<strategy>``: every m-subset of the M snapshots under the
  subset strategies (RQ3: where each selector's choice ranks among all subsets);
- with ``--selectors``: the members each selector picks on this run (the run's own sampled
  transitions; no new env samples), recorded beside the returns.

All policies step in lockstep: one fused forward of the M members per step over every live
episode, so evaluating 20 policies costs little more than evaluating one. One JSON per run is
written to ``--out`` (``<run>.json``); ``experiments/summarize.py`` turns them into tables.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from seerl.atomic import write_text_atomic  # noqa: E402
from seerl.bundle import load_bundle  # noqa: E402
from seerl.combine import MemberOutputs, combine, member_outputs  # noqa: E402
from seerl.ensemble import action_kind  # noqa: E402
from seerl.envspec import make_env  # noqa: E402
from seerl.spaces import BoxSpace, check_observations  # noqa: E402
from seerl.strategies import strategies_for  # noqa: E402

VOTES = ("majority_vote", "soft_vote")  # the strategies whose ties draw from the seed


@dataclass(frozen=True)
class Policy:
    label: str
    rows: tuple[int, ...]  # positions of the bundle's members (all M loaded, in index order)
    strategy: str


@dataclass
class Episode:
    policy: int
    k: int
    env: object
    obs: np.ndarray
    total: float = 0.0
    steps: int = 0


def _policies(bundle, kind: str, subsets: bool, subset_strategies: list[str]) -> list[Policy]:
    indices = bundle.member_indices  # all M
    selected = tuple(i for i, r in enumerate(bundle.members) if r.get("selected"))
    strategies = strategies_for(kind)
    single = strategies[0]
    out = [Policy(f"ensemble/{s}", selected, s) for s in strategies]
    out += [Policy(f"member/{indices[i]}", (i,), single) for i in range(len(indices))]
    m = len(selected)
    if subsets and 1 < m < len(indices):
        for rows in itertools.combinations(range(len(indices)), m):
            name = ",".join(str(indices[i]) for i in rows)
            out += [Policy(f"subset/{name}/{s}", rows, s) for s in subset_strategies]
    return out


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
) -> dict:
    """Returns {label: [return per episode]} plus what was evaluated; see the module docstring."""
    bundle = load_bundle(bundle_dir, members="all")
    ensemble = bundle.ensemble()
    kind = action_kind(bundle.action_space)
    space = bundle.action_space
    box = isinstance(space, BoxSpace)
    sub = subset_strategies or strategies_for(kind)[:1]
    policies = _policies(bundle, kind, subsets, sub)
    weights = np.asarray(bundle.weights, dtype=np.float64)  # (M,)
    heads = tuple(spec.head for spec in bundle.specs)
    returns: dict[str, list[float | None]] = {p.label: [] for p in policies}
    slots: dict[str, dict[int, float]] = {p.label: {} for p in policies}
    lengths: dict[str, int] = {p.label: 0 for p in policies}  # env steps spent on each policy
    n_sub = episodes if subset_episodes is None else min(subset_episodes, episodes)
    queue = [
        (p, k)
        for k in range(episodes)
        for p in range(len(policies))
        if k < n_sub or not policies[p].label.startswith("subset/")
    ]
    live: list[Episode] = []
    spare: list = []
    steps_total = 0

    def start(p: int, k: int) -> Episode:
        env = spare.pop() if spare else make_env(bundle.manifest["env"])
        obs, _ = env.reset(seed=seed + k)
        return Episode(p, k, env, np.asarray(obs))

    while queue or live:
        while queue and len(live) < max_live:
            live.append(start(*queue.pop(0)))
        batch = check_observations(
            np.stack([e.obs for e in live]), bundle.observation_space, batched=True
        )
        out = member_outputs(ensemble, batch)  # every member on every live episode
        actions: list = [None] * len(live)
        by_policy: dict[int, list[int]] = {}
        for j, e in enumerate(live):
            by_policy.setdefault(e.policy, []).append(j)
        for p, js in by_policy.items():
            pol = policies[p]
            rows = np.asarray(pol.rows)
            w = weights[rows]
            w = w / w.sum() if w.sum() > 0 else np.full(len(rows), 1.0 / len(rows))
            # Vote ties draw from the request seed, one uniform per row of a call: each episode
            # gets its own call seeded by (episode, step), so paired episodes of two policies
            # break their ties alike whatever else is in the batch.
            vote = pol.strategy in VOTES
            calls = [[j] for j in js] if vote else [js]
            for call in calls:
                cols = np.asarray(call)
                part = MemberOutputs(*(None if f is None else f[:, cols] for f in out))
                e0 = live[call[0]]
                combined = combine(
                    part,
                    kind=kind,
                    head=heads,  # one per loaded member (a mixed bundle has several)
                    action_shape=tuple(space.shape),
                    rows=rows,
                    strategy=pol.strategy,
                    weights=w,
                    low=space.low if box else None,
                    high=space.high if box else None,
                    seed=(e0.k * 1_000_003 + e0.steps) % 2**31,
                )
                for c, j in enumerate(call):
                    actions[j] = combined.actions[c]
        still = []
        for e, a in zip(live, actions, strict=True):
            obs, reward, terminated, truncated, _ = e.env.step(a if box else int(a))
            e.total += float(reward)
            e.steps += 1
            steps_total += 1
            lengths[policies[e.policy].label] += 1
            limit = max_episode_steps is not None and e.steps >= max_episode_steps
            if terminated or truncated or limit:
                slots[policies[e.policy].label][e.k] = e.total
                spare.append(e.env)
            else:
                e.obs = np.asarray(obs)
                still.append(e)
        live = still
    for env in spare:
        env.close()
    for label, by_k in slots.items():
        returns[label] = [by_k[k] for k in sorted(by_k)]
    indices = bundle.member_indices
    return {
        "bundle": str(bundle_dir),
        "bundle_id": bundle.id,
        "kind": kind,
        "members": indices,
        "selected": [indices[i] for i, r in enumerate(bundle.members) if r.get("selected")],
        "weights": [float(w) for w in weights],
        "last_member": indices[-1],
        "episodes": episodes,
        "subset_episodes": n_sub,
        "seed": seed,
        "env_steps": steps_total,
        "env_steps_per_policy": lengths,
        "returns": returns,
        "mean": {k: float(np.mean(v)) for k, v in returns.items()},
    }


def selector_choices(run_dir: Path, selectors: list[str]) -> dict:
    """The members each selector picks on the run (its own transitions), and the QP diagnostics."""
    from trainer.select_run import run_selection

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
        doc = evaluate_policies(
            run_dir / "bundle",
            episodes=args.episodes,
            seed=args.seed,
            subsets=args.subsets,
            subset_strategies=args.subset_strategies.split(",") if args.subset_strategies else None,
            subset_episodes=args.subset_episodes,
            max_episode_steps=args.max_episode_steps,
        )
        doc["run"] = run_dir.name
        doc["spec"] = done["spec"]
        doc["train_seconds"] = done.get("seconds")
        selection = json.loads((run_dir / "bundle" / "selection.json").read_text())
        doc["selection"] = {k: selection.get(k) for k in ("selector", "chosen", "weights", "w")}
        doc["kl_mean"] = selection.get("kl_mean")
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
