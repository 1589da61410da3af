"""SEERL's training overhead: a plain SB3 learner vs the same learner under ``trainer.train``.

Same env, seed, env steps and hyperparameters (the SEERL preset, resolved once); the plain run uses
a constant learning rate and no callback, the SEERL run adds the Eq. 1 schedule, M snapshots
(model + resume state, written atomically), the transition reservoir and progress.csv. Runs
alternate plain/SEERL per repeat so machine-load drift hits both; the table reports medians of
wall-clock and of process CPU time (the latter is less disturbed by other load on the machine).
Every timed run happens in a fresh Python process (``--child``), after an untimed warm-up run of
the same side in that process: runs sharing one process were seen to drift by 20-30 % with their
position in the sequence (allocator and GC state), which swamps a 3 % target.
Target: overhead <= 3 %.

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

import torch
from stable_baselines3.common.logger import Logger

from trainer.envs import build_vec_env
from trainer.learners import get_algo, sb3_kwargs
from trainer.schedule import cyclic_cosine_lr
from trainer.train import resolve_config, train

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
    """Eq. 1 from SB3's own progress (t = (1 - progress_remaining) * T): the cyclic schedule with
    no SEERL machinery, so the plain learner follows the same learning path as the SEERL run."""

    def __init__(self, alpha0: float, total: int, cycles: int) -> None:
        self.alpha0, self.total, self.cycles = alpha0, total, cycles

    def __call__(self, progress_remaining: float) -> float:
        t = round((1.0 - progress_remaining) * self.total) + 1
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
            ProgressCyclicRate(config.lr_max, config.timesteps, config.cycles)
            if cyclic
            else config.lr_max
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


def child(side: str, case: str, scale: float, threads: int) -> None:
    """One timed run of ``side`` for ``case`` in this (fresh) process; prints [wall, cpu]."""
    torch.set_num_threads(threads)
    _, env_id, algo, steps, cycles, overrides = next(c for c in CASES if c[0] == case)
    config = resolve_config(
        env_id, algo, int(steps * scale), cycles=cycles, settings=overrides, progress_bar=False
    )
    # The first learn() in a process pays for lazy imports and torch's first calls (~2 s).
    warm = resolve_config(
        env_id, algo, min(int(steps * scale), 2_000), cycles=3, settings=overrides,
        progress_bar=False,
    )  # fmt: skip
    SIDES[side](warm)
    print(json.dumps(list(SIDES[side](config))), flush=True)


def timed_in_child(side: str, case: str, args: argparse.Namespace) -> tuple[float, float]:
    cmd = [sys.executable, __file__, "--child", side, "--case", case]
    cmd += ["--scale", str(args.scale), "--threads", str(args.threads)]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    wall, cpu = json.loads(out.strip().splitlines()[-1])
    return wall, cpu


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
    parser.add_argument("--child", choices=sorted(SIDES), help=argparse.SUPPRESS)
    parser.add_argument("--case", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args.child, args.case, args.scale, args.threads)
        return
    wanted = None if args.algos == "all" else set(args.algos.split(","))
    torch.set_num_threads(args.threads)
    rows = []
    for name, env_id, algo, steps, cycles, overrides in CASES:
        if wanted is not None and algo not in wanted:
            continue
        config = resolve_config(
            env_id,
            algo,
            int(steps * args.scale),
            cycles=cycles,
            settings=overrides,
            progress_bar=False,
        )
        plain, cyclic, seerl = [], [], []
        for r in range(args.repeats):
            plain.append(timed_in_child("plain", name, args))
            if args.cyclic_plain:
                cyclic.append(timed_in_child("cyclic", name, args))
            seerl.append(timed_in_child("seerl", name, args))
            print(f"{name}: repeat {r + 1}/{args.repeats} done", flush=True)
        sides = [("plain", plain), ("seerl", seerl)] + ([("cyclic", cyclic)] if cyclic else [])
        med = {
            f"{side}_{kind}": statistics.median(x[i] for x in runs)
            for side, runs in sides
            for i, kind in ((0, "wall"), (1, "cpu"))
        }
        row = {
            "case": name,
            "env": env_id,
            "algo": algo,
            "timesteps": config.timesteps,
            "cycles": cycles,
            "n_envs": config.n_envs,
            "plain_wall_s": [x[0] for x in plain],
            "seerl_wall_s": [x[0] for x in seerl],
            "plain_cpu_s": [x[1] for x in plain],
            "seerl_cpu_s": [x[1] for x in seerl],
            **{f"{k}_median_s": v for k, v in med.items()},
            "overhead_wall_pct": 100.0 * (med["seerl_wall"] / med["plain_wall"] - 1),
            "overhead_cpu_pct": 100.0 * (med["seerl_cpu"] / med["plain_cpu"] - 1),
        }
        if cyclic:
            # SEERL's own machinery: the plain learner on the same cyclic schedule vs SEERL
            row["cyclic_wall_s"] = [x[0] for x in cyclic]
            row["overhead_vs_cyclic_wall_pct"] = 100.0 * (
                med["seerl_wall"] / med["cyclic_wall"] - 1
            )
            row["overhead_vs_cyclic_cpu_pct"] = 100.0 * (med["seerl_cpu"] / med["cyclic_cpu"] - 1)
            print(
                f"{name}: plain on the cyclic schedule {med['cyclic_wall']:.2f}s -> SEERL "
                f"{med['seerl_wall']:.2f}s ({row['overhead_vs_cyclic_wall_pct']:+.1f}%)",
                flush=True,
            )
        rows.append(row)
        print(
            f"{name}: wall {med['plain_wall']:.2f}s -> {med['seerl_wall']:.2f}s "
            f"({row['overhead_wall_pct']:+.1f}%), cpu {med['plain_cpu']:.2f}s -> "
            f"{med['seerl_cpu']:.2f}s ({row['overhead_cpu_pct']:+.1f}%)",
            flush=True,
        )
    header = (
        "| case | T | M | n_envs | plain wall (s) | SEERL wall (s) | wall overhead "
        "| plain CPU (s) | SEERL CPU (s) | CPU overhead |\n|---|---|---|---|---|---|---|---|---|---|"
    )
    lines = [header] + [
        f"| {r['case']} | {r['timesteps']} | {r['cycles']} | {r['n_envs']} | "
        f"{r['plain_wall_median_s']:.2f} | {r['seerl_wall_median_s']:.2f} | "
        f"{r['overhead_wall_pct']:+.1f}% | {r['plain_cpu_median_s']:.2f} | "
        f"{r['seerl_cpu_median_s']:.2f} | {r['overhead_cpu_pct']:+.1f}% |"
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
                "results": rows,
                "table": "\n".join(lines),
            },
            indent=2,
        )
        + "\n"
    )


if __name__ == "__main__":
    main()
