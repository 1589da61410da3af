"""Small-budget validation of Rainbow, ACER and ACKTR against SB3 learners.

Rainbow vs SB3 DQN / sb3-contrib QR-DQN (same env steps), ACER and ACKTR vs SB3 A2C; each with
its trainer preset (``trainer.presets.resolve`` / ``trainer.learners.algos.EXTRA_PRESETS``, classic family) plus
the per-env overrides in ``ENV_OVERRIDES`` (RL Zoo's tuned values where it has them), at a
constant learning rate (the base learners themselves, no cyclic schedule). Score: mean return of
deterministic evaluation episodes after training, plus the mean training return of the last 100
episodes; mean +- std over seeds. Writes ``results.json`` and ``results.md`` to ``--out``.

With ``--runs-file`` every finished run is appended there as one JSON line and runs already in
it are skipped, so an interrupted validation resumes where it stopped.

    .venv/bin/python experiments/algos/validate.py --seeds 0 1 2
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch
from sb3_contrib import QRDQN
from stable_baselines3 import A2C, DQN
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from trainer.learners.algos import ACER, ACKTR, EXTRA_PRESETS, Rainbow
from trainer.learners.record import sb3_kwargs
from trainer.presets.resolve import PRESETS, split_settings

HERE = Path(__file__).resolve().parent
CLASSES = {"rainbow": Rainbow, "dqn": DQN, "qrdqn": QRDQN, "acer": ACER, "acktr": ACKTR, "a2c": A2C}
COMPARISONS = {"rainbow": ["dqn", "qrdqn"], "acer": ["a2c"], "acktr": ["a2c"]}
Q_LEARNERS = ("rainbow", "dqn", "qrdqn")

# RL Zoo's tuned Acrobot-v1 values for DQN (rl-baselines3-zoo hyperparams/dqn.yml at ce95481, the
# 100k-step entry) and QR-DQN (hyperparams/qrdqn.yml: the same, plus
# 25 quantiles): one gradient step per env step, like Rainbow's classic preset.
_ZOO_ACROBOT_Q = {
    "alpha0": 6.3e-4,
    "batch_size": 128,
    "buffer_size": 50_000,
    "learning_starts": 0,
    "gamma": 0.99,
    "target_update_interval": 250,
    "train_freq": 4,
    "gradient_steps": -1,
    "exploration_fraction": 0.12,
    "exploration_final_eps": 0.1,
    "policy_kwargs": {"net_arch": [256, 256]},
}
# LunarLander: RL Zoo's A2C entry (hyperparams/a2c.yml, LunarLander-v2: 8 envs, 5 steps,
# gamma 0.995, lr lin_8.3e-4 -> constant here, ent_coef 1e-5); ACER/ACKTR get the same gamma.
ENV_OVERRIDES: dict[tuple[str, str], dict] = {
    ("dqn", "Acrobot-v1"): _ZOO_ACROBOT_Q,
    ("qrdqn", "Acrobot-v1"): {
        **_ZOO_ACROBOT_Q,
        "policy_kwargs": {"net_arch": [256, 256], "n_quantiles": 25},
    },
    ("a2c", "LunarLander-v3"): {
        "n_envs": 8,
        "n_steps": 5,
        "gamma": 0.995,
        "ent_coef": 1e-5,
        "alpha0": 8.3e-4,
    },
    ("acer", "LunarLander-v3"): {"gamma": 0.995},
    ("acktr", "LunarLander-v3"): {"gamma": 0.995},
}


def learner_settings(algo: str, env_id: str) -> dict:
    """The classic preset of ``algo`` with the env's overrides applied on top."""
    settings = dict({**PRESETS, **EXTRA_PRESETS}[(algo, "classic")])
    settings.update(ENV_OVERRIDES.get((algo, env_id), {}))
    return settings


def run_one(algo: str, env_id: str, steps: int, seed: int, eval_episodes: int) -> dict:
    """Train one learner with its classic preset; return its scores and wall time."""
    fields, hyper = split_settings(learner_settings(algo, env_id))
    env = make_vec_env(env_id, n_envs=int(fields.get("n_envs", 1)), seed=seed)
    kwargs = sb3_kwargs(hyper, algo=algo, action_space=env.action_space)
    model = CLASSES[algo](
        "MlpPolicy", env, learning_rate=float(fields["alpha0"]), seed=seed, device="cpu", **kwargs
    )
    start, cpu_start = time.time(), time.process_time()
    model.learn(total_timesteps=steps)
    wall, cpu = time.time() - start, time.process_time() - cpu_start
    eval_env = make_vec_env(env_id, n_envs=1, seed=10_000 + seed)
    returns, _ = evaluate_policy(
        model,
        eval_env,
        n_eval_episodes=eval_episodes,
        deterministic=True,
        return_episode_rewards=True,
    )
    train_return = float(np.mean([ep["r"] for ep in model.ep_info_buffer]))
    return {
        "algo": algo,
        "env": env_id,
        "seed": seed,
        "steps": steps,
        "eval_return": float(np.mean(returns)),
        "train_return_last100": train_return,
        "wall_s": round(wall, 1),
        "cpu_s": round(cpu, 1),
    }


def summarize(runs: list[dict]) -> dict[str, dict]:
    table: dict[str, dict] = {}
    for algo in dict.fromkeys(r["algo"] for r in runs):
        rows = [r for r in runs if r["algo"] == algo]
        ev = np.array([r["eval_return"] for r in rows])
        tr = np.array([r["train_return_last100"] for r in rows])
        table[algo] = {
            "steps": rows[0]["steps"],
            "seeds": [r["seed"] for r in rows],
            "eval_mean": float(ev.mean()),
            "eval_std": float(ev.std()),
            "train_mean": float(tr.mean()),
            "train_std": float(tr.std()),
            "wall_s_per_run": float(np.mean([r["wall_s"] for r in rows])),
            "cpu_s_per_run": float(np.mean([r.get("cpu_s", r["wall_s"]) for r in rows])),
        }
    return table


def write_markdown(path: Path, table: dict, command: str, total_cpu: float, env_id: str) -> None:
    lines = [
        f"# Validation on {env_id} (CPU, torch threads = 1)",
        "",
        f"Command: `{command}`  ",
        f"Training time, summed over runs: {total_cpu / 60:.1f} min CPU",
        "",
        "| learner | steps | eval return (mean ± std) | train return, last 100 ep. | CPU s / run |",
        "|---|---|---|---|---|",
    ]
    for algo, row in table.items():
        lines.append(
            f"| {algo} | {row['steps']} | {row['eval_mean']:.1f} ± {row['eval_std']:.1f} | "
            f"{row['train_mean']:.1f} ± {row['train_std']:.1f} | {row['cpu_s_per_run']:.0f} |"
        )
    pairs = [
        f"{a} vs {b}" for a, bs in COMPARISONS.items() for b in bs if a in table and b in table
    ]
    lines += ["", "Pairs compared: " + ", ".join(pairs)]
    path.write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("--algos", nargs="+", default=list(CLASSES))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument(
        "--q-steps", type=int, default=40_000, help="env steps, Rainbow, DQN and QR-DQN"
    )
    parser.add_argument("--pg-steps", type=int, default=50_000, help="env steps, ACER/ACKTR/A2C")
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--out", type=Path, default=HERE)
    parser.add_argument(
        "--runs-file",
        type=Path,
        help="append each finished run here as a JSON line; runs already in it are skipped "
        "(resume) and included in the tables",
    )
    parser.add_argument(
        "--runs-from",
        nargs="+",
        type=Path,
        help="only tabulate: read the per-run JSON lines of earlier runs' logs (runs split "
        "across processes), write the tables, train nothing",
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    command = "OMP_NUM_THREADS=1 .venv/bin/python experiments/algos/validate.py " + shlex.join(
        sys.argv[1:] if argv is None else argv
    )
    runs: list[dict] = []
    if args.runs_from:
        runs = [json.loads(line) for log in args.runs_from for line in log.read_text().splitlines()
                if line.startswith('{"algo"')]  # fmt: skip
        args.algos = []
    done: list[dict] = []
    if args.runs_file and args.runs_file.exists():
        done = [json.loads(line) for line in args.runs_file.read_text().splitlines() if line]
    for algo in args.algos:
        steps = args.q_steps if algo in Q_LEARNERS else args.pg_steps
        for seed in args.seeds:
            key = (algo, args.env, steps, seed)
            prior = [r for r in done if (r["algo"], r.get("env"), r["steps"], r["seed"]) == key]
            if prior:
                runs.append(prior[-1])
                print(f"skip {key}: already in {args.runs_file}", flush=True)
                continue
            runs.append(run_one(algo, args.env, steps, seed, args.eval_episodes))
            print(json.dumps(runs[-1]), flush=True)
            if args.runs_file:
                args.runs_file.parent.mkdir(parents=True, exist_ok=True)
                with args.runs_file.open("a") as f:
                    f.write(json.dumps(runs[-1]) + "\n")
    total = sum(r.get("cpu_s", r["wall_s"]) for r in runs)  # wall time shares cores, pauses
    table = summarize(runs)
    args.out.mkdir(parents=True, exist_ok=True)
    result = {"env": args.env, "command": command, "cpu_s": total, "table": table, "runs": runs}
    (args.out / "results.json").write_text(json.dumps(result, indent=2) + "\n")
    write_markdown(args.out / "results.md", table, command, total, args.env)
    print((args.out / "results.md").read_text())


if __name__ == "__main__":
    main()
