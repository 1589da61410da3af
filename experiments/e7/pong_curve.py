"""The learning curve of a Pong run: its training returns over env steps, and the greedy games.

    .venv/bin/python experiments/e7/pong_curve.py RUN_DIR [RUN_DIR ...] [--zoo LOG_DIR ...] \
        --out experiments/e7

Reads each run's ``progress.csv`` (SB3's ``rollout/ep_rew_mean``: the mean score of the last 100
whole games the 16 training envs finished, unclipped: SB3's Monitor sits under the Atari wrappers)
and, when the run finished, its ``done.json`` (the greedy evaluation games). ``--zoo`` adds an RL
Zoo run (``python -m rl_zoo3.train ... -f LOGS``; LOG_DIR is ``LOGS/a2c/PongNoFrameskip-v4_1``)
from its Monitor files: every finished game of the 16 envs in wall-clock order, its length in
frames / 4 (the frame skip) counted as env steps, the mean of the last 100 at each game. Writes
``pong_curve.png`` and ``pong_curve.json`` (the curve's points, per run) and prints one line per
run. A random policy scores about -20.7 on Pong.
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
from pathlib import Path

RANDOM_PONG = -20.7  # RL Zoo's / the DQN papers' random-policy score on Pong


def curve(run: Path) -> list[tuple[int, float]]:
    """(env steps, rollout/ep_rew_mean) rows of a run's progress.csv, in order."""
    points = []
    with (run / "progress.csv").open() as f:
        for row in csv.DictReader(f):
            steps, value = row.get("time/total_timesteps"), row.get("rollout/ep_rew_mean")
            if steps and value:
                points.append((int(float(steps)), float(value)))
    return points


FRAME_SKIP = 4  # SB3's AtariWrapper: one env step is 4 frames; RL Zoo's Monitor counts frames


def zoo_curve(log_dir: Path, every: int = 16) -> list[tuple[int, float]]:
    """(env steps, mean of the last 100 games) of an RL Zoo run, from its ``*.monitor.csv``:
    every ``every``-th game, as SB3's logger samples its own mean."""
    games = []
    for path in sorted(log_dir.glob("*.monitor.csv")):
        with path.open() as f:
            next(f)  # the Monitor's JSON header line
            games += [(float(r["t"]), float(r["r"]), int(r["l"])) for r in csv.DictReader(f)]
    games.sort()
    points, frames, last = [], 0, []
    for k, (_, score, length) in enumerate(games):
        frames += length
        last = [*last[-99:], score]
        if k % every == every - 1 or k == len(games) - 1:
            points.append((frames // FRAME_SKIP, statistics.fmean(last)))
    return points


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="*", type=Path, help="run directories (seerl train --out)")
    parser.add_argument(
        "--zoo", nargs="*", type=Path, default=[], metavar="LOG_DIR",
        help="RL Zoo runs: LOGS/a2c/PongNoFrameskip-v4_1 directories with *.monitor.csv",
    )  # fmt: skip
    parser.add_argument("--out", type=Path, required=True, help="directory for the figure")
    args = parser.parse_args(argv)
    doc = {}
    for run in args.runs:
        points = curve(run)
        if not points:
            parser.error(f"{run}: no rollout/ep_rew_mean rows in progress.csv")
        done = run / "done.json"
        games = json.loads(done.read_text())["returns"] if done.is_file() else None
        doc[run.name] = {"curve": points, "greedy_games": games}
        last = points[-1]
        greedy = (
            f"greedy {statistics.fmean(games):.1f} over {len(games)} games"
            if games
            else "not finished"
        )
        print(f"{run.name}: {last[1]:.2f} at {last[0]:,} steps (training games); {greedy}")
    for log_dir in args.zoo:
        points = zoo_curve(log_dir)
        if not points:
            parser.error(f"{log_dir}: no finished game in *.monitor.csv")
        name = f"rl_zoo3.train ({log_dir.name})"
        doc[name] = {"curve": points, "greedy_games": None}
        print(f"{name}: {points[-1][1]:.2f} at {points[-1][0]:,} steps (training games)")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    for name, entry in doc.items():
        steps, values = zip(*entry["curve"], strict=True)
        ax.plot([s / 1e6 for s in steps], values, label=name)
    ax.axhline(RANDOM_PONG, color="grey", linestyle=":", label="random policy (-20.7)")
    ax.set_xlabel("env steps (millions)")
    ax.set_ylabel("training score (mean of last 100 games)")
    ax.set_title("PongNoFrameskip-v4, A2C, RL Zoo's atari preset")
    ax.legend(fontsize=7)
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out / "pong_curve.png", dpi=120)
    (args.out / "pong_curve.json").write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {args.out / 'pong_curve.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
