"""Regenerate the small real bundles shipped in ``seerl/bundles/`` with the project's own trainer.

    .venv/bin/python scripts/make_embedded_bundles.py            # both
    .venv/bin/python scripts/make_embedded_bundles.py pendulum-sac

Each is a real SEERL run (cyclic cosine LR, M = 5 snapshots, QP selection of m = 3) at a size
that trains in a few minutes on 2 CPU cores. The run directories go to ``runs/embedded/``
(not committed); only the bundles are copied into the package.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from seerl.bundle import verify_bundle  # noqa: E402
from seerl.cli import main as seerl_main  # noqa: E402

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


def build(name: str) -> Path:
    run_dir = ROOT / "runs" / "embedded" / name
    code = seerl_main(["train", *RECIPES[name], "--out", str(run_dir), "--force"])
    if code:
        raise SystemExit(f"training {name} failed with exit status {code}")
    verify_bundle(run_dir / "bundle")
    target = ROOT / "seerl" / "bundles" / name
    tmp = target.with_name(f".{name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(run_dir / "bundle", tmp)
    shutil.rmtree(target, ignore_errors=True)
    tmp.rename(target)
    verify_bundle(target)
    return target


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", default=sorted(RECIPES), help=f"of {sorted(RECIPES)}")
    args = parser.parse_args()
    for name in args.names:
        if name not in RECIPES:
            parser.error(f"unknown bundle {name!r}; choose from {sorted(RECIPES)}")
        print(f"embedded bundle {name}: {build(name)}")


if __name__ == "__main__":
    main()
