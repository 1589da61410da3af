"""How long would Rainbow-DER at 100k Atari steps take on this CPU? A short timed run.

Runs the project's Rainbow with its data-efficient Atari preset (``EXTRA_PRESETS[("rainbow",
"atari")]``: one update per env step after 1,600 random steps) on the trainer's Atari env stack
(standard preprocessing, 4-frame stack, clipped rewards) for ``--steps`` env steps, times the
warm-up (no updates) and the learning phase separately, and extrapolates the learning phase's
rate to 100k steps. An estimate from a short run, not a result of the 100k run.

    OMP_NUM_THREADS=1 .venv/bin/python experiments/algos/der_timing.py --env ALE/Pong-v5 --steps 3600
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from stable_baselines3.common.callbacks import BaseCallback

from trainer.envs import build_vec_env, default_env_spec
from trainer.learners.algos import EXTRA_PRESETS, Rainbow
from trainer.learners.record import sb3_kwargs
from trainer.presets.resolve import split_settings

HERE = Path(__file__).resolve().parent


class PhaseClock(BaseCallback):
    """Wall and CPU time at the env step where updates start."""

    def __init__(self, learning_starts: int) -> None:
        super().__init__()
        self.learning_starts = learning_starts
        self.mark: tuple[float, float] | None = None

    def _on_step(self) -> bool:
        if self.mark is None and self.num_timesteps >= self.learning_starts:
            self.mark = (time.perf_counter(), time.process_time())
        return True


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="ALE/Pong-v5")
    parser.add_argument("--steps", type=int, default=3_600)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=HERE / "der_timing.json")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    fields, hyper = split_settings(dict(EXTRA_PRESETS[("rainbow", "atari")]))
    venv = build_vec_env(
        default_env_spec(args.env, "atari"), n_envs=1, seed=args.seed, clip_reward=True
    )
    kwargs = sb3_kwargs(hyper, algo="rainbow", action_space=venv.action_space)
    model = Rainbow(
        fields["policy"], venv, learning_rate=float(fields["alpha0"]), seed=args.seed,
        device="cpu", **kwargs,
    )  # fmt: skip
    starts = int(hyper["learning_starts"])
    clock = PhaseClock(starts)
    t0 = (time.perf_counter(), time.process_time())
    model.learn(total_timesteps=args.steps, callback=clock)
    t1 = (time.perf_counter(), time.process_time())
    assert clock.mark is not None, "--steps must exceed the preset's learning_starts"
    learn_steps = args.steps - starts
    wall_per_step = (t1[0] - clock.mark[0]) / learn_steps
    cpu_per_step = (t1[1] - clock.mark[1]) / learn_steps
    result = {
        "env": args.env,
        "steps": args.steps,
        "learning_starts": starts,
        "warmup_wall_s": clock.mark[0] - t0[0],
        "learning_wall_s": t1[0] - clock.mark[0],
        "learning_cpu_s": t1[1] - clock.mark[1],
        "learning_cpu_ms_per_step": 1000 * cpu_per_step,
        "estimated_100k_hours_cpu": (100_000 - starts) * cpu_per_step / 3600
        + (clock.mark[1] - t0[1]) / 3600,
        "estimated_100k_hours_wall": (100_000 - starts) * wall_per_step / 3600
        + (clock.mark[0] - t0[0]) / 3600,
    }
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
