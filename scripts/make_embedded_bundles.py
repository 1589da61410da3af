"""Regenerate the small real bundles shipped in ``seerl/bundles/`` with the project's own trainer.

    .venv/bin/python scripts/make_embedded_bundles.py            # both
    .venv/bin/python scripts/make_embedded_bundles.py pendulum-sac
    .venv/bin/python scripts/make_embedded_bundles.py --refresh-manifests   # no training

Each is a real SEERL run with the shipped defaults (cyclic cosine LR at the alpha0 rule's rate,
M = 5 snapshots, each measured on 10 greedy episodes, eval-return selection of m = 3, the weight
average, and the decision on 20 paired episodes) at a size that trains in minutes on 2 CPU cores. The run directories go to ``runs/embedded/``
(not committed); only the bundles are copied into the package.

``--refresh-manifests`` retrains nothing: it adds to each shipped manifest the fields that newer
exporters write and that follow from the manifest itself (``schedule``, from ``algorithm``'s
``alpha0``/``timesteps``/``cycles``/``baseline``). The manifest is not among the hashed files and
the bundle id hashes only the files, so every sha256 and the id stay as they were (checked).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from seerl.bundle import verify_bundle  # noqa: E402
from seerl.cli import main as seerl_main  # noqa: E402
from seerl.lr_schedule import read_schedule  # noqa: E402

# name -> seerl train arguments
RECIPES: dict[str, list[str]] = {
    "pendulum-sac": [
        "Pendulum-v1",
        "--algo",
        "sac",
        "--timesteps",
        "15000",
        "--cycles",
        "5",
        "--members",
        "3",
        "--seed",
        "0",
    ],
    # 100k SAC steps: ~50 min on one core here (run in the background, or adopt a finished run of
    # the same recipe with --from-run, e.g. experiments/e2's seerl seed-0 run)
    "hopper-sac": [
        "Hopper-v5",
        "--algo",
        "sac",
        "--timesteps",
        "100000",
        "--cycles",
        "5",
        "--members",
        "3",
        "--seed",
        "0",
    ],
    "cartpole-a2c": [
        "CartPole-v1",
        "--algo",
        "a2c",
        "--timesteps",
        "100000",
        "--cycles",
        "5",
        "--members",
        "3",
        "--seed",
        "0",
        "--n-envs",
        "8",
    ],
}


RECIPE_KEYS = {"--timesteps": "timesteps", "--cycles": "cycles", "--seed": "seed", "--algo": "algo"}


def check_run_matches(name: str, run_dir: Path) -> None:
    """Refuse to adopt a run that is not the recipe's: env, learner, T, M, seed and alpha0 (the
    one the recipe resolves to today, by the alpha0 rule) must match."""
    from trainer.config import TrainRequest
    from trainer.snapshots.store import load_config
    from trainer.training.train import resolve_config

    config = load_config(run_dir).to_json()  # reads run directories that still say lr_max
    recipe_args = dict(zip(RECIPES[name][1::2], RECIPES[name][2::2], strict=True))
    today = resolve_config(
        TrainRequest(
            RECIPES[name][0],
            recipe_args["--algo"],
            int(recipe_args["--timesteps"]),
            cycles=int(recipe_args["--cycles"]),
            progress_bar=False,
        )
    )
    if not math.isclose(float(config["alpha0"]), float(today.alpha0), rel_tol=1e-9):
        raise SystemExit(
            f"{run_dir} trained at alpha0 = {config['alpha0']}, the recipe's is {today.alpha0}"
        )
    recipe = RECIPES[name]
    want = {"env_id": recipe[0]}
    want |= {
        RECIPE_KEYS[k]: v
        for k, v in zip(recipe[1::2], recipe[2::2], strict=True)
        if k in RECIPE_KEYS
    }
    for key, value in want.items():
        if str(config.get(key)) != str(value):
            raise SystemExit(
                f"{run_dir} is not the {name} recipe: {key} = {config.get(key)!r}, want {value!r}"
            )


def build(name: str, from_run: Path | None = None) -> Path:
    if from_run is None:
        run_dir = ROOT / "runs" / "embedded" / name
        code = seerl_main(["train", *RECIPES[name], "--out", str(run_dir), "--force"])
        if code:
            raise SystemExit(f"training {name} failed with exit status {code}")
    else:  # a finished run of the same recipe: selection again with this code, then copy
        run_dir = from_run
        check_run_matches(name, run_dir)
        members = RECIPES[name][RECIPES[name].index("--members") + 1]
        code = seerl_main(
            ["select", str(run_dir), "--members", members, "--selector", "eval-return",
             "--out", str(run_dir / "bundle")]
        )  # fmt: skip
        if code:
            raise SystemExit(f"selection on {run_dir} failed with exit status {code}")
    verify_bundle(run_dir / "bundle")
    target = ROOT / "seerl" / "bundles" / name
    tmp = target.with_name(f".{name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(run_dir / "bundle", tmp)
    shutil.rmtree(target, ignore_errors=True)
    tmp.rename(target)
    verify_bundle(target)
    return target


def refresh_manifest(name: str) -> Path:
    """Add the derivable newer fields to a shipped manifest, atomically; nothing else changes."""
    target = ROOT / "seerl" / "bundles" / name
    before = verify_bundle(target)
    schedule, why = read_schedule({k: v for k, v in before.items() if k != "schedule"})
    if schedule is None:
        raise SystemExit(f"{name}: cannot derive the schedule: {why}")
    manifest: dict = {}
    for key, value in before.items():  # the exporter's order: schedule right after algorithm
        if key != "schedule":
            manifest[key] = value
        if key == "algorithm":
            manifest["schedule"] = schedule.to_json()
    path = target / "manifest.json"
    tmp = path.with_name(".manifest.json.tmp")
    with open(tmp, "w") as fh:
        fh.write(json.dumps(manifest, indent=2, allow_nan=False) + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    tmp.replace(path)
    after = verify_bundle(target)
    if after["bundle_id"] != before["bundle_id"] or after["files"] != before["files"]:
        raise SystemExit(f"{name}: refreshing the manifest changed the bundle id or its files")
    return target


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", default=sorted(RECIPES), help=f"of {sorted(RECIPES)}")
    parser.add_argument(
        "--from-run",
        type=Path,
        default=None,
        help="adopt this finished run of the recipe (selection is run again) instead of training",
    )
    parser.add_argument(
        "--refresh-manifests",
        action="store_true",
        help="add derivable newer manifest fields (schedule) without retraining",
    )
    args = parser.parse_args()
    for name in args.names:
        if name not in RECIPES:
            parser.error(f"unknown bundle {name!r}; choose from {sorted(RECIPES)}")
        if args.refresh_manifests:
            print(f"embedded bundle {name}: manifest refreshed: {refresh_manifest(name)}")
        else:
            print(f"embedded bundle {name}: {build(name, args.from_run)}")


if __name__ == "__main__":
    main()
