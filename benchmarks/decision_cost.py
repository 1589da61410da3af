"""What serving the measured winner costs: measured returns per snapshot and the decision, next
to the training they follow, in one run per case.

Each case trains one real SEERL run with the shipped defaults (10 measuring episodes per
snapshot, 20 decision and 20 confirmation episodes) and reads the costs the run records: every
snapshot's ``eval`` (env steps, seconds) and the manifest's ``decision`` (env steps, seconds).
The training's own wall time is measured around ``train()`` in the same process, so the shares
compare numbers taken side by side on the same (noisy) machine.

Run: ``.venv/bin/python benchmarks/decision_cost.py [--cases cartpole-a2c,pendulum-sac]``.
Writes ``benchmarks/results/decision.json`` (rows of cases not run are kept) and prints a
markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

from seerl.atomic import write_text_atomic  # noqa: E402
from seerl.bundle import read_manifest  # noqa: E402
from trainer.config import TrainRequest  # noqa: E402
from trainer.selection.select import select_and_export  # noqa: E402
from trainer.snapshots.store import list_snapshots  # noqa: E402
from trainer.training.train import resolve_config, train  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "decision.json"
CASES: dict[str, tuple[str, str, int]] = {  # name -> (env, algo, T)
    "cartpole-a2c": ("CartPole-v1", "a2c", 50_000),
    "pendulum-sac": ("Pendulum-v1", "sac", 10_000),
}


def measure(name: str) -> dict:
    env_id, algo, timesteps = CASES[name]
    with tempfile.TemporaryDirectory(prefix="decision-bench-") as tmp:
        run_dir = Path(tmp) / "run"
        config = resolve_config(TrainRequest(env_id, algo, timesteps, progress_bar=False))
        start = time.perf_counter()
        train(config, run_dir)
        train_s = time.perf_counter() - start
        start = time.perf_counter()
        bundle = select_and_export(run_dir, progress=False)
        select_s = time.perf_counter() - start
        measured = [r["eval"] for r in list_snapshots(run_dir)]
        decision = read_manifest(bundle)["decision"]
    eval_s = sum(m["seconds"] for m in measured)
    # the measuring happens inside train(): the learner's own time is what is left
    learn_s = train_s - eval_s
    return {
        "case": name,
        "env": env_id,
        "algo": algo,
        "timesteps": timesteps,
        "snapshots": len(measured),
        "measure_episodes": measured[0]["episodes"],
        "decide_episodes": decision["decide_episodes"],
        "confirm_episodes": decision["confirm_episodes"],
        "candidates": len(decision["candidates"]),
        "train_s": train_s,
        "learn_s": learn_s,
        "measure_env_steps": sum(m["env_steps"] for m in measured),
        "measure_s": eval_s,
        "decision_env_steps": decision["env_steps"],
        "decision_s": decision["seconds"],
        "select_and_decide_s": select_s,
        "measure_share_of_learning": eval_s / learn_s,
        "decision_share_of_learning": decision["seconds"] / learn_s,
        "winner": decision["winner"]["name"],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", default=",".join(CASES), help=f"comma list of {list(CASES)}")
    args = parser.parse_args(argv)
    names = [c for c in args.cases.split(",") if c]
    unknown = [c for c in names if c not in CASES]
    if unknown:
        parser.error(f"unknown cases {unknown}; choose from {list(CASES)}")
    torch.set_num_threads(1)
    kept = json.loads(RESULTS.read_text())["rows"] if RESULTS.is_file() else []
    rows = {r["case"]: r for r in kept}
    for name in names:
        rows[name] = measure(name)
        print(f"{name}: done", file=sys.stderr, flush=True)
    ordered = [rows[n] for n in CASES if n in rows]
    doc = {
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "torch_threads": 1,
        "rows": ordered,
    }
    write_text_atomic(RESULTS, json.dumps(doc, indent=1) + "\n")
    print(_readme().decision_section())
    return 0


def _readme():
    """benchmarks/make_readme.py, whose section renders the table (one renderer for both)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "make_readme", Path(__file__).with_name("make_readme.py")
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


if __name__ == "__main__":
    raise SystemExit(main())
