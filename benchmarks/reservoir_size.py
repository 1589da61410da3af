"""Size on disk of the transition sample at K = 10,000 on real Pong A2C frames, per layout.

A real ``seerl train`` run (A2C, ALE/Pong-v5 with the trainer's Atari wrappers: (4, 84, 84) uint8
stacked frames, the RL Zoo preset's 16 envs) of ``--timesteps`` env steps fills the reservoir
(K = ``--k``) and keeps sampling; its last snapshot's ``reservoir.npz`` is then written again in
each layout and read back:

- ``earlier``: every field as is, uncompressed (``np.savez``; what runs wrote before);
- ``compressed``: every field, ``np.savez_compressed``;
- ``frames once``: s' stored as its one new frame (``trainer.reservoir.encode_sample``),
  uncompressed;
- ``frames once + compressed``: both (what ``Reservoir.save`` writes now).

Every layout must read back bit-identical to the sample (checked here), so selection sees the
same transitions. Times are one measurement each on this machine (2 shared CPUs): indicative only.

Run: ``.venv/bin/python benchmarks/reservoir_size.py [--timesteps 12000] [--k 10000]``.
Writes ``benchmarks/results/reservoir_size.json`` and prints a markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from trainer.config import TrainRequest
from trainer.reservoir import FIELDS, Reservoir, decode_sample, encode_sample
from trainer.snapshots.store import RESERVOIR, list_snapshots, snapshot_dir
from trainer.training.train import resolve_config, train

RESULTS = Path(__file__).parent / "results" / "reservoir_size.json"

LAYOUTS: dict[str, tuple[Callable, bool]] = {  # name -> (np.savez or savez_compressed, encode)
    "earlier": (np.savez, False),
    "compressed": (np.savez_compressed, False),
    "frames once": (np.savez, True),
    "frames once + compressed": (np.savez_compressed, True),
}


def dir_bytes(root: Path) -> int:
    """Bytes of the files under ``root``, each inode once (transitions.npz is a hard link)."""
    seen, total = set(), 0
    for path in root.rglob("*"):
        if path.is_file():
            st = path.stat()
            if (st.st_dev, st.st_ino) not in seen:
                seen.add((st.st_dev, st.st_ino))
                total += st.st_size
    return total


def measure(sample: dict[str, np.ndarray], out: Path) -> list[dict]:
    rows = []
    for name, (save, encode) in LAYOUTS.items():
        path = out / f"{name.replace(' ', '_').replace('+', 'and')}.npz"
        start = time.perf_counter()
        stored = encode_sample(sample) if encode else sample
        with open(path, "wb") as fh:
            save(fh, **stored)
        save_s = time.perf_counter() - start
        start = time.perf_counter()
        with np.load(path, allow_pickle=False) as data:
            back = decode_sample(data)
        load_s = time.perf_counter() - start
        for field in FIELDS:  # what selection reads must not change
            assert back[field].dtype == sample[field].dtype, (name, field)
            assert np.array_equal(back[field], sample[field]), (name, field)
        rows.append(
            {
                "layout": name,
                "bytes": path.stat().st_size,
                "bytes_per_transition": path.stat().st_size / len(sample["rewards"]),
                "save_s": save_s,
                "load_s": load_s,
                "bit_identical": True,
            }
        )
        path.unlink()
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="ALE/Pong-v5", help="Atari env id")
    parser.add_argument("--timesteps", type=int, default=12_000, help="env steps of the run")
    parser.add_argument("--k", type=int, default=10_000, help="reservoir size K")
    parser.add_argument("--seed", type=int, default=0, help="run seed")
    parser.add_argument("--out", type=Path, default=RESULTS, help="results JSON")
    args = parser.parse_args()
    torch.set_num_threads(1)

    with tempfile.TemporaryDirectory(prefix="seerl-reservoir-") as tmp:
        run_dir = Path(tmp) / "run"
        config = resolve_config(
            TrainRequest(
                args.env,
                "a2c",
                args.timesteps,
                cycles=2,
                members=1,
                seed=args.seed,
                settings={"reservoir_size": args.k},
                progress_bar=False,
            )
        )
        start = time.perf_counter()
        train(config, run_dir)
        train_s = time.perf_counter() - start
        last = list_snapshots(run_dir)[-1]
        reservoir_file = snapshot_dir(run_dir, last["cycle"]) / RESERVOIR
        run_bytes = dir_bytes(run_dir)
        reservoir_bytes = reservoir_file.stat().st_size
        res = Reservoir.load(reservoir_file)
        sample = dict(zip(FIELDS, res.transitions(), strict=True))
        rows = measure(sample, Path(tmp))

    earlier = rows[0]["bytes"]
    obs = sample["obs"]
    document = {
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "numpy": np.__version__,
        },
        "run": {
            "env": args.env,
            "algo": "a2c",
            "timesteps": args.timesteps,
            "n_envs": config.n_envs,
            "k": args.k,
            "transitions_offered": res.seen,
            "transitions_kept": len(sample["rewards"]),
            "obs_shape": list(obs.shape[1:]),
            "obs_dtype": str(obs.dtype),
            "train_s": train_s,
            "run_dir_bytes": run_bytes,
            "run_dir_bytes_earlier_layout": run_bytes - reservoir_bytes + earlier,
        },
        "rows": [{**r, "ratio_to_earlier": r["bytes"] / earlier} for r in rows],
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(document, indent=2) + "\n")

    mb = 1e6
    print(
        f"{args.env} A2C, {args.timesteps} env steps, K = {len(sample['rewards'])} of "
        f"{res.seen} transitions, obs {tuple(obs.shape[1:])} {obs.dtype}\n"
    )
    print("| layout | MB | bytes / transition | x earlier | save s | load s | bit-identical |")
    print("|---|---:|---:|---:|---:|---:|---|")
    for r in document["rows"]:
        print(
            f"| {r['layout']} | {r['bytes'] / mb:.1f} | {r['bytes_per_transition']:.0f} "
            f"| {r['ratio_to_earlier']:.3f} | {r['save_s']:.2f} | {r['load_s']:.2f} | yes |"
        )
    run = document["run"]
    print(
        f"\nrun directory: {run['run_dir_bytes'] / mb:.1f} MB "
        f"(earlier layout: {run['run_dir_bytes_earlier_layout'] / mb:.1f} MB)"
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
