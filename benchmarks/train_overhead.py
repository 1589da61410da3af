"""SEERL's training overhead: a plain SB3 learner vs the same learner under ``trainer.training.train``.

Same env, seed, env steps and hyperparameters (the SEERL preset, resolved once); the plain run uses
a constant learning rate and no callback (``--cyclic-plain`` adds the plain learner on exactly the
SEERL run's Eq. 1 rates), the SEERL run adds the Eq. 1 schedule, M snapshots (model + resume
state, written atomically), the transition reservoir and progress.csv. Every timed run happens in
a fresh Python process (``--child``), after an untimed warm-up run of the same side in that
process (runs sharing one process drifted by 20-30 % with their position in the sequence). The
sides run back to back in each repeat, in an order rotated per repeat; the table reports the
median over repeats of the per-repeat CPU-time ratio with a 95 % bootstrap interval, and ``--aa``
adds the plain learner timed twice per repeat: the noise floor of the measurement itself (about
+-10 % on the shared VM this was written on, more than the 3 % target;
``train_instructions.py`` counts instructions instead). Target: overhead <= 3 %.

    python benchmarks/train_overhead.py [--repeats 3] [--scale 1.0]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from stable_baselines3.common.logger import Logger

from trainer.config import TrainRequest
from trainer.envs import build_vec_env
from trainer.learners.record import sb3_kwargs
from trainer.learners.registry import get_algo
from trainer.schedule import cyclic_cosine_lr
from trainer.training.train import resolve_config, train

# (name, env, algo, timesteps, cycles, overrides)
CASES = [
    ("CartPole A2C", "CartPole-v1", "a2c", 16_000, 5, {}),
    ("CartPole PPO", "CartPole-v1", "ppo", 16_000, 5, {}),
    ("Pendulum SAC", "Pendulum-v1", "sac", 2_000, 5, {}),
]
RESULTS = Path(__file__).parent / "results" / "train_overhead.json"


def _clock() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def _since(start: tuple[float, float]) -> tuple[float, float]:
    wall, cpu = _clock()
    return wall - start[0], cpu - start[1]


class ProgressCyclicRate:
    """Eq. 1 from SB3's own progress (t = (1 - progress_remaining) * T = num_timesteps at the
    update, the step SEERL's callback hands its schedule): the cyclic schedule with no SEERL
    machinery. Where the rollout divides the cycle (every case here) the plain learner then gets
    the very rates of the SEERL run at every update and plays the same episodes (checked on A2C
    CartPole: the same 1,000 rates and 450 episodes in 40k steps; with t + 1, as before, the
    rates differed by ~1e-5 relative and the runs' episodes diverged)."""

    def __init__(self, alpha0: float, total: int, cycles: int) -> None:
        self.alpha0, self.total, self.cycles = alpha0, total, cycles

    def __call__(self, progress_remaining: float) -> float:
        t = round((1.0 - progress_remaining) * self.total)
        return cyclic_cosine_lr(min(t, self.total), alpha0=self.alpha0, total=self.total,
                                cycles=self.cycles)  # fmt: skip


def plain_run(config, *, cyclic: bool = False) -> tuple[float, float]:
    """The base learner alone: same env stack (minus the recorder), same kwargs; a constant rate,
    or with ``cyclic`` Eq. 1 computed inside SB3's schedule call (no callback, no snapshots, no
    reservoir)."""
    spec = get_algo(config.algo)
    venv = build_vec_env(
        config.env, n_envs=config.n_envs, seed=config.seed, normalize=config.normalize
    )
    kwargs = sb3_kwargs(
        {**config.hyperparameters, "action_noise_sigma": config.action_noise_sigma},
        algo=spec.name,
        action_space=venv.action_space,
    )
    start = _clock()
    model = spec.cls(
        config.policy,
        venv,
        learning_rate=(
            ProgressCyclicRate(config.alpha0, config.timesteps, config.cycles)
            if cyclic
            else config.alpha0
        ),
        seed=config.seed,
        device="cpu",
        verbose=0,
        **kwargs,
    )
    model.set_logger(Logger(folder=None, output_formats=[]))
    model.learn(total_timesteps=config.timesteps)
    elapsed = _since(start)
    venv.close()
    return elapsed


def seerl_run(config) -> tuple[float, float]:
    with tempfile.TemporaryDirectory() as tmp:
        start = _clock()
        train(config, Path(tmp) / "run")
        return _since(start)


SIDES = {
    "plain": lambda config: plain_run(config),
    "cyclic": lambda config: plain_run(config, cyclic=True),
    "seerl": seerl_run,
}


def case_config(case: str, steps: int | None = None, *, scale: float = 1.0):
    """The resolved config of ``case`` at ``steps`` env steps (default: its own, times scale)."""
    _, env_id, algo, own_steps, cycles, overrides = next(c for c in CASES if c[0] == case)
    steps = int(own_steps * scale) if steps is None else steps
    return resolve_config(
        TrainRequest(env_id, algo, steps, cycles=cycles, settings=overrides, progress_bar=False)
    )


def child(side: str, case: str, scale: float, threads: int) -> None:
    """One timed run of ``side`` for ``case`` in this (fresh) process; prints [wall, cpu]."""
    torch.set_num_threads(threads)
    config = case_config(case, scale=scale)
    # The first learn() in a process pays for lazy imports and torch's first calls (~2 s).
    overrides = next(c for c in CASES if c[0] == case)[5]
    warm = resolve_config(TrainRequest(
        config.env_id, config.algo, min(config.timesteps, 2_000), cycles=3, settings=overrides,
        progress_bar=False,
    ))  # fmt: skip
    SIDES[side](warm)
    print(json.dumps(list(SIDES[side](config))), flush=True)


def timed_in_child(side: str, case: str, args: argparse.Namespace) -> tuple[float, float]:
    cmd = [sys.executable, __file__, "--child", side, "--case", case]
    cmd += ["--scale", str(args.scale), "--threads", str(args.threads)]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    wall, cpu = json.loads(out.strip().splitlines()[-1])
    return wall, cpu


def paired(numerator: list[float], denominator: list[float], seed: int = 0) -> dict:
    """Per-repeat ratios of two sides (run back to back, order rotated): median and a 95 %
    bootstrap interval of the median, in percent over 1."""
    ratios = np.asarray(numerator) / np.asarray(denominator)
    rng = np.random.default_rng(seed)
    boot = np.median(rng.choice(ratios, size=(4000, len(ratios))), axis=1)
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return {
        "ratios": ratios.round(4).tolist(),
        "median_pct": 100.0 * (float(np.median(ratios)) - 1),
        "ci95_pct": [100.0 * (lo - 1), 100.0 * (hi - 1)],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="runs per side and case")
    parser.add_argument("--scale", type=float, default=1.0, help="multiply every case's steps")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1 = less noise)")
    parser.add_argument(
        "--algos", default="all", help="comma-separated algorithms of the cases to run (all)"
    )
    parser.add_argument("--out", type=Path, default=RESULTS, help=f"results JSON ({RESULTS})")
    parser.add_argument(
        "--cyclic-plain",
        action="store_true",
        help="also time the plain learner on the same Eq. 1 schedule (isolates SEERL's own cost)",
    )
    parser.add_argument(
        "--aa",
        action="store_true",
        help="also time the plain learner a second time per repeat: the plain-vs-plain ratio is "
        "the measurement's own noise floor",
    )
    parser.add_argument("--child", choices=sorted(SIDES), help=argparse.SUPPRESS)
    parser.add_argument("--case", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args.child, args.case, args.scale, args.threads)
        return
    wanted = None if args.algos == "all" else set(args.algos.split(","))
    torch.set_num_threads(args.threads)
    sides = ["plain"] + (["cyclic"] if args.cyclic_plain else []) + ["seerl"]
    sides += ["plain_again"] if args.aa else []
    rows = []
    for name, env_id, algo, steps, cycles, overrides in CASES:
        if wanted is not None and algo not in wanted:
            continue
        config = resolve_config(
            TrainRequest(
                env_id,
                algo,
                int(steps * args.scale),
                cycles=cycles,
                settings=overrides,
                progress_bar=False,
            )
        )
        runs: dict[str, list[tuple[float, float]]] = {side: [] for side in sides}
        for r in range(args.repeats):
            # Rotate the order, so that a drift of the machine's speed within a repeat does not
            # always hit the same side.
            for side in sides[r % len(sides) :] + sides[: r % len(sides)]:
                child_side = "plain" if side == "plain_again" else side
                runs[side].append(timed_in_child(child_side, name, args))
            print(f"{name}: repeat {r + 1}/{args.repeats} done", flush=True)
        med = {
            f"{side}_{kind}": statistics.median(x[i] for x in runs[side])
            for side in sides
            for i, kind in ((0, "wall"), (1, "cpu"))
        }
        wall = {side: [x[0] for x in runs[side]] for side in sides}
        cpu = {side: [x[1] for x in runs[side]] for side in sides}
        row = {
            "case": name,
            "env": env_id,
            "algo": algo,
            "timesteps": config.timesteps,
            "cycles": cycles,
            "n_envs": config.n_envs,
            **{f"{side}_wall_s": wall[side] for side in sides},
            **{f"{side}_cpu_s": cpu[side] for side in sides},
            **{f"{k}_median_s": v for k, v in med.items()},
            "overhead_wall_pct": 100.0 * (med["seerl_wall"] / med["plain_wall"] - 1),
            "overhead_cpu_pct": 100.0 * (med["seerl_cpu"] / med["plain_cpu"] - 1),
            "paired_cpu_vs_plain": paired(cpu["seerl"], cpu["plain"]),
            # run-to-run spread of the plain learner: (max - min) / median of its CPU times
            "plain_cpu_spread_pct": 100.0
            * (max(cpu["plain"]) - min(cpu["plain"]))
            / med["plain_cpu"],
        }
        if args.cyclic_plain:
            # SEERL's own machinery: the plain learner on the same cyclic schedule vs SEERL
            row["overhead_vs_cyclic_wall_pct"] = 100.0 * (
                med["seerl_wall"] / med["cyclic_wall"] - 1
            )
            row["overhead_vs_cyclic_cpu_pct"] = 100.0 * (med["seerl_cpu"] / med["cyclic_cpu"] - 1)
            row["paired_cpu_vs_cyclic"] = paired(cpu["seerl"], cpu["cyclic"])
        if args.aa:
            row["paired_cpu_plain_vs_plain"] = paired(cpu["plain_again"], cpu["plain"])
        rows.append(row)
        for key, label in (
            ("paired_cpu_vs_plain", "vs plain"),
            ("paired_cpu_vs_cyclic", "vs plain on Eq. 1"),
            ("paired_cpu_plain_vs_plain", "plain vs plain (noise)"),
        ):
            if key in row:
                p = row[key]
                print(
                    f"{name}: CPU {label}: median of paired ratios {p['median_pct']:+.1f}% "
                    f"(95% CI {p['ci95_pct'][0]:+.1f}% .. {p['ci95_pct'][1]:+.1f}%)",
                    flush=True,
                )

    def pct(row: dict, key: str) -> str:
        if key not in row:
            return "-"
        p = row[key]
        return f"{p['median_pct']:+.1f}% [{p['ci95_pct'][0]:+.1f}, {p['ci95_pct'][1]:+.1f}]"

    header = (
        "| case | T | M | n_envs | plain CPU (s) | SEERL CPU (s) | overhead vs plain "
        "| vs plain on Eq. 1 | plain vs plain (noise) |\n|---|---|---|---|---|---|---|---|---|"
    )
    lines = [header] + [
        f"| {r['case']} | {r['timesteps']} | {r['cycles']} | {r['n_envs']} | "
        f"{r['plain_cpu_median_s']:.2f} | {r['seerl_cpu_median_s']:.2f} | "
        f"{pct(r, 'paired_cpu_vs_plain')} | {pct(r, 'paired_cpu_vs_cyclic')} | "
        f"{pct(r, 'paired_cpu_plain_vs_plain')} |"
        for r in rows
    ]
    print("\n".join(lines))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(
            {
                "benchmark": "train_overhead",
                "repeats": args.repeats,
                "threads": args.threads,
                "machine": platform.platform(),
                "python": platform.python_version(),
                "torch": torch.__version__,
                "target_overhead_pct": 3.0,
                "statistic": "median over repeats of the per-repeat CPU-time ratio (sides run "
                "back to back in fresh processes, order rotated), 95% bootstrap CI in brackets",
                "results": rows,
                "table": "\n".join(lines),
            },
            indent=2,
        )
        + "\n"
    )


if __name__ == "__main__":
    main()
