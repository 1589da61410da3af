"""SEERL's training overhead in executed instructions (valgrind's callgrind): free of machine noise.

Wall-clock on this shared VM moves 10-20 % between identical runs (``train_overhead.py`` reports
that noise floor); instruction counts do not: one torch thread and the same seed give the same
work. Each side (the plain learner on the same Eq. 1 schedule, and SEERL) runs in a fresh process
under callgrind at two lengths, the two sides of a length side by side (one per core):

- per env step: (I(long) - I(short)) / (long - short), imports and start-up cancel;
- fixed: what SEERL adds at the short length beyond its per-step part (snapshots, config, ...);
- total at ``--at`` steps: SEERL's extra instructions over the plain learner's for the training
  alone (per-step x T + fixed), in percent.

Instructions are not time (cache misses and IPC differ), so this complements ``train_overhead.py``
rather than replacing it. Needs ``valgrind``; it runs ~50x slower than native: A2C on CartPole at
8k and 24k steps takes ~12 min on two cores. Writes
``benchmarks/results/train_instructions_<algo>.json`` and prints a table.

    python benchmarks/train_instructions.py [--algo a2c] [--short 8000] [--long 24000] [--at 80000]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

RESULTS = Path(__file__).parent / "results"
SIDES = ("cyclic", "seerl")


def child(side: str, case: str, steps: int) -> None:
    """One run of ``side`` for ``case`` at ``steps`` env steps in this process (no warm-up)."""
    import torch

    sys.path.insert(0, str(Path(__file__).parent))
    import train_overhead

    torch.set_num_threads(1)
    train_overhead.SIDES[side](train_overhead.case_config(case, steps))


def instructions(side: str, case: str, steps: int, tmp: Path) -> int:
    """Instructions callgrind counted for one child run (the whole process)."""
    out = tmp / f"{side}-{steps}.callgrind"
    cmd = ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", sys.executable]
    cmd += [__file__, "--child", side, "--case", case, "--steps", str(steps)]
    # A fixed hash seed: str hashing and set order change the instruction count otherwise.
    env = {**os.environ, "PYTHONHASHSEED": "0"}
    subprocess.run(cmd, check=True, capture_output=True, text=True, env=env)
    match = re.search(r"^summary:\s+(\d+)", out.read_text(errors="replace"), re.MULTILINE)
    if match is None:
        raise RuntimeError(f"no instruction summary in {out}")
    return int(match.group(1))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", default="a2c", choices=["a2c", "ppo"], help="CartPole case")
    parser.add_argument("--short", type=int, default=8_000, help="env steps of the short runs")
    parser.add_argument("--long", type=int, default=24_000, help="env steps of the long runs")
    parser.add_argument("--at", type=int, default=80_000, help="report the total at T steps")
    parser.add_argument("--child", choices=SIDES, help=argparse.SUPPRESS)
    parser.add_argument("--case", help=argparse.SUPPRESS)
    parser.add_argument("--steps", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        child(args.child, args.case, args.steps)
        return 0
    if shutil.which("valgrind") is None:
        parser.error("valgrind is not installed (apt-get install valgrind)")
    if not 0 < args.short < args.long:
        parser.error("--short must be > 0 and < --long")
    case = {"a2c": "CartPole A2C", "ppo": "CartPole PPO"}[args.algo]
    counts: dict[tuple[str, int], int] = {}
    with tempfile.TemporaryDirectory() as tmp, ThreadPoolExecutor(max_workers=2) as pool:
        for steps in (args.short, args.long):
            print(f"{case}: {steps} steps, both sides under callgrind ...", flush=True)
            jobs = {side: pool.submit(instructions, side, case, steps, Path(tmp)) for side in SIDES}
            for side, job in jobs.items():
                counts[(side, steps)] = job.result()
    span = args.long - args.short
    per_step = {s: (counts[(s, args.long)] - counts[(s, args.short)]) / span for s in SIDES}
    extra_per_step = per_step["seerl"] - per_step["cyclic"]
    fixed = counts[("seerl", args.short)] - counts[("cyclic", args.short)]
    fixed -= extra_per_step * args.short
    plain_training = per_step["cyclic"] * args.at
    total_pct = 100.0 * (extra_per_step * args.at + fixed) / plain_training
    result = {
        "benchmark": "train_instructions",
        "case": case,
        "short_steps": args.short,
        "long_steps": args.long,
        "at_steps": args.at,
        "instructions": {f"{s}_{n}": counts[(s, n)] for s, n in counts},
        "per_env_step": per_step,
        "per_step_overhead_pct": 100.0 * extra_per_step / per_step["cyclic"],
        "fixed_overhead_instructions": fixed,
        "fixed_in_env_steps_of_the_plain_learner": fixed / per_step["cyclic"],
        "total_overhead_at_pct": total_pct,
        "machine": platform.platform(),
        "python": platform.python_version(),
    }
    table = "\n".join(
        [
            "| case | instr./env step, plain on Eq. 1 | SEERL | per-step overhead "
            f"| SEERL fixed (instr.) | overhead at T = {args.at} |",
            "|---|---|---|---|---|---|",
            f"| {case} | {per_step['cyclic']:,.0f} | {per_step['seerl']:,.0f} "
            f"| {result['per_step_overhead_pct']:+.2f}% | {fixed / 1e6:,.0f} M "
            f"| {total_pct:+.2f}% |",
        ]
    )
    result["table"] = table
    print(table)
    RESULTS.mkdir(parents=True, exist_ok=True)
    out = RESULTS / f"train_instructions_{args.algo}.json"
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
