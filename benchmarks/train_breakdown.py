"""Where SEERL's training time goes: timers around the pieces it adds to a plain SB3 learner.

Runs the plain learner on the same Eq. 1 schedule (``train_overhead.plain_run(cyclic=True)``) and
the SEERL run (``trainer.training.train``) of one case, alternating, with wall-clock timers wrapped around
the learner's rollout and update phases and around SEERL's own pieces: the transition recorder
(the VecEnv wrapper, the inner env step excluded), the reservoir, the callback, the snapshots.
Prints a table and writes ``benchmarks/results/train_breakdown_<algo>.json``. A profile of shares, not a
race: the timers add ~1 µs per wrapped call.

    python benchmarks/train_breakdown.py --algo ppo --timesteps 80000 --repeats 2
"""

from __future__ import annotations

import argparse
import collections
import functools
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import torch
from stable_baselines3.common.vec_env import DummyVecEnv

sys.path.insert(0, str(Path(__file__).resolve().parent))
import train_overhead

import trainer.envs as envs
import trainer.reservoir as reservoir
import trainer.training.callbacks as callbacks
import trainer.training.train as train_module
from trainer.config import TrainRequest
from trainer.learners.registry import get_algo
from trainer.training.train import resolve_config

RESULTS = Path(__file__).parent / "results"
TIMES: dict[str, list] = collections.defaultdict(lambda: [0, 0.0])


def _wrap(owner, name: str, key: str) -> None:
    inner = getattr(owner, name)

    @functools.wraps(inner)
    def timed(*args, **kwargs):
        start = time.perf_counter()
        try:
            return inner(*args, **kwargs)
        finally:
            entry = TIMES[key]
            entry[0] += 1
            entry[1] += time.perf_counter() - start

    setattr(owner, name, timed)


def instrument(algo_cls) -> None:
    _wrap(algo_cls, "train", "learner update (train)")
    _wrap(algo_cls, "collect_rollouts", "rollouts (collect_rollouts)")
    _wrap(DummyVecEnv, "step_wait", "env step (DummyVecEnv)")
    _wrap(envs.TransitionRecorder, "step", "recorder step (env step included)")
    _wrap(reservoir.Reservoir, "add", "reservoir add")
    _wrap(callbacks.SeerlCallback, "_on_step", "callback on_step")
    _wrap(train_module, "save_snapshot", "snapshots (save_snapshot)")


def measure(fn) -> dict:
    TIMES.clear()
    start = time.perf_counter()
    fn()
    total = time.perf_counter() - start
    out = {"total_s": total}
    out.update({k: {"calls": n, "s": t} for k, (n, t) in TIMES.items()})
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("--algo", default="ppo")
    parser.add_argument("--timesteps", type=int, default=80_000)
    parser.add_argument("--cycles", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument(
        "--out", type=Path, help="default: benchmarks/results/train_breakdown_<algo>.json"
    )
    args = parser.parse_args(argv)
    args.out = args.out or RESULTS / f"train_breakdown_{args.algo}.json"
    torch.set_num_threads(1)
    config = resolve_config(
        TrainRequest(
            args.env, args.algo, args.timesteps, cycles=args.cycles, settings={}, progress_bar=False
        )
    )
    spec = get_algo(config.algo)
    instrument(spec.cls)
    warm = resolve_config(
        TrainRequest(
            args.env,
            args.algo,
            min(args.timesteps, 2_000),
            cycles=3,
            settings={},
            progress_bar=False,
        )
    )
    train_overhead.plain_run(warm)
    train_overhead.seerl_run(warm)
    runs: dict[str, list[dict]] = {"plain_cyclic": [], "seerl": []}
    for r in range(args.repeats):
        runs["plain_cyclic"].append(measure(lambda: train_overhead.plain_run(config, cyclic=True)))
        runs["seerl"].append(measure(lambda: train_overhead.seerl_run(config)))
        print(f"repeat {r + 1}/{args.repeats} done", flush=True)

    def med(side: str, key: str) -> float:
        values = [run[key]["s"] if key != "total_s" else run[key] for run in runs[side]]
        return statistics.median(values)

    seerl_total = med("seerl", "total_s")
    keys = sorted({k for run in runs["seerl"] for k in run if k != "total_s"})
    rows = []
    for key in keys:
        plain = med("plain_cyclic", key) if all(key in r for r in runs["plain_cyclic"]) else None
        rows.append({"piece": key, "plain_s": plain, "seerl_s": med("seerl", key)})
    recorder = med("seerl", "recorder step (env step included)")
    inner = med("seerl", "env step (DummyVecEnv)")
    added = {
        "recorder wrapper incl. reservoir": recorder - inner,
        "reservoir add": med("seerl", "reservoir add"),
        "callback on_step": med("seerl", "callback on_step"),
        "snapshots": med("seerl", "snapshots (save_snapshot)"),
    }
    result = {
        "machine": {"python": platform.python_version(), "torch": torch.__version__},
        "case": {"env": args.env, "algo": args.algo, "timesteps": args.timesteps},
        "repeats": args.repeats,
        "totals_s": {side: med(side, "total_s") for side in runs},
        "pieces": rows,
        "seerl_added_share_of_seerl_total": {k: v / seerl_total for k, v in added.items()},
        "runs": runs,
    }
    print(f"\n{args.algo} on {args.env}, T = {args.timesteps}, medians of {args.repeats}")
    print("| piece | plain, cyclic (s) | SEERL (s) |\n|---|---:|---:|")
    print(f"| total | {result['totals_s']['plain_cyclic']:.2f} | {seerl_total:.2f} |")
    for row in rows:
        plain = "—" if row["plain_s"] is None else f"{row['plain_s']:.2f}"
        print(f"| {row['piece']} | {plain} | {row['seerl_s']:.3f} |")
    print("\nSEERL's own pieces, share of the SEERL run:")
    for k, v in result["seerl_added_share_of_seerl_total"].items():
        print(f"  {k}: {100 * v:.2f} %")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
