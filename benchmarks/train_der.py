"""What a 100k-step data-efficient Rainbow run costs here, and where the time goes.

For each network (DER's own two-layer conv net, the preset's; and the Nature CNN, for the ratio),
in one process and alternating: a real ``seerl train``-path run (``trainer.training.train``, plain
schedule, no measurement) of ``--warmup`` random steps (DER's replay start, 1,600) then
``--updates`` steps with one update each, with wall-clock timers around acting, the env step,
storing the transition, replay sampling (n-step gathering included), the priority update and the
whole update; and the bound: a plain torch loop over the same networks (an online forward and
backward at batch 32, the double-Q and target forwards, Adam) and a batch-1 action forward. The
100k projection is warm-up steps at their measured cost plus the rest at the per-update cost;
``ratio to bound`` divides it by the bound's 100k cost (pure compute, no env, no replay).
Prints a table and writes ``benchmarks/results/train_der.json``. A profile of shares; the timers
add ~1 µs per wrapped call.

    python benchmarks/train_der.py --updates 1500
"""

from __future__ import annotations

import argparse
import collections
import functools
import json
import platform
import statistics
import sys
import time
from pathlib import Path
from tempfile import TemporaryDirectory

import numpy as np
import torch
from stable_baselines3.common.vec_env import DummyVecEnv

from trainer.config import TrainRequest
from trainer.envs import build_vec_env
from trainer.learners.algos.rainbow import Rainbow
from trainer.learners.algos.rainbow_net import project_distribution
from trainer.learners.algos.replay import PrioritizedNStepReplayBuffer
from trainer.learners.record import sb3_kwargs
from trainer.training.train import resolve_config, train

sys.path.insert(0, str(Path(__file__).resolve().parent))
from der_tables import der_tables

RESULTS = Path(__file__).parent / "results" / "train_der.json"
TOTAL = 100_000  # Atari 100k: agent steps
NETWORKS = {
    "der": {},  # the rainbow Atari preset: DER's network
    "nature": {"policy_kwargs": {"net_arch": [256], "conv_trunk": None}},
}
TIMES: dict[tuple[str, str], list] = collections.defaultdict(lambda: [0, 0.0])
PHASE = ["warm-up"]  # "warm-up" (random actions, no updates) or "learning", set when acting
NESTED = ("replay sample (n-step)", "priority update")  # timed inside the update
PIECES = {
    "update (whole)": (Rainbow, "train"),
    "acting": (Rainbow, "_sample_action"),
    "env step": (DummyVecEnv, "step_wait"),
    "store transition": (PrioritizedNStepReplayBuffer, "add"),
    "replay sample (n-step)": (PrioritizedNStepReplayBuffer, "sample"),
    "priority update": (PrioritizedNStepReplayBuffer, "update_priorities"),
}


def _wrap(owner, name: str, key: str) -> None:
    inner = getattr(owner, name)

    @functools.wraps(inner)
    def timed(*args, **kwargs):
        if key == "acting":  # every step acts first: the step's phase
            model = args[0]
            PHASE[0] = "learning" if model.num_timesteps >= model.learning_starts else "warm-up"
        start = time.perf_counter()
        try:
            return inner(*args, **kwargs)
        finally:
            entry = TIMES[PHASE[0], key]
            entry[0] += 1
            entry[1] += time.perf_counter() - start

    setattr(owner, name, timed)


def _settings(network: str) -> dict:
    return json.loads(json.dumps(NETWORKS[network]))  # a copy (conv_trunk null: SB3's NatureCNN)


def real_run(env_id: str, network: str, warmup: int, updates: int, seed: int) -> dict:
    """One plain run (one learner, one cycle, its constant rate) of warmup + updates steps; the
    timers' totals."""
    config = resolve_config(TrainRequest(env_id, "rainbow", warmup + updates, cycles=1, members=1,
                            baseline="independent", selector="last-m", eval_episodes=0,
                            decide_episodes=0, settings=_settings(network), seed=seed,
                            progress_bar=False))  # fmt: skip
    assert config.hyperparameters["learning_starts"] == warmup, "--warmup must be the preset's"
    TIMES.clear()
    with TemporaryDirectory(prefix="seerl-der-") as tmp:
        start = time.perf_counter()
        train(config, Path(tmp) / "run")
        total = time.perf_counter() - start
    pieces: dict[str, dict] = {}
    for (phase, key), (n, t) in TIMES.items():
        pieces.setdefault(phase, {})[key] = {"calls": n, "s": t}
    return {"total_s": total, "pieces": pieces}


def bound(env_id: str, network: str, repeats: int, seed: int) -> dict:
    """Plain torch over the run's own networks: ms per update at batch 32, ms per action."""
    config = resolve_config(TrainRequest(env_id, "rainbow", 2000, cycles=1, members=1, baseline="independent",
                            settings=_settings(network), selector="last-m", eval_episodes=0,
                            decide_episodes=0, progress_bar=False, seed=seed))  # fmt: skip
    venv = build_vec_env(config.env, n_envs=1, seed=seed)
    kwargs = sb3_kwargs(config.hyperparameters, algo="rainbow", action_space=venv.action_space)
    model = Rainbow(config.policy, venv, learning_rate=1e-4, seed=seed, device="cpu", **kwargs)
    online, target, optimizer = model.q_net, model.q_net_target, model.policy.optimizer
    rng = np.random.default_rng(seed)
    shape = (32, *venv.observation_space.shape)
    obs = torch.as_tensor(rng.integers(0, 256, shape, dtype=np.uint8))
    next_obs = torch.as_tensor(rng.integers(0, 256, shape, dtype=np.uint8))
    actions = torch.as_tensor(rng.integers(0, venv.action_space.n, 32))
    returns, discounts = torch.zeros(32), torch.full((32,), 0.99**20)

    def update() -> None:
        with torch.no_grad():
            x = online.prepare(next_obs)
            best = online.q_values(x, prepared=True).argmax(1)
            nxt = target.logits(x, prepared=True)[torch.arange(32), best].softmax(-1)
            goal = project_distribution(nxt, returns, discounts, online.support)
        logits = online.logits(obs)[torch.arange(32), actions]
        loss = -(goal * logits.log_softmax(-1)).sum(-1).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    def act() -> None:
        with torch.no_grad():
            online.q_values(obs[:1]).argmax(1)

    out = {}
    for name, fn, n in (("update_ms", update, 200), ("action_ms", act, 1000)):
        for _ in range(20):
            fn()
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            for _ in range(n):
                fn()
            times.append((time.perf_counter() - start) / n * 1e3)
        out[name] = statistics.median(times)
    venv.close()
    return out


def summarise(run: dict, warmup: int, updates: int, lower: dict) -> dict:
    """Per-step costs of each phase (warm-up, learning), ms; the 100k projection from them."""
    timed = {phase: sum(v["s"] for k, v in pieces.items() if k not in NESTED)
             for phase, pieces in run["pieces"].items()}  # fmt: skip
    other_ms = (run["total_s"] - sum(timed.values())) / (warmup + updates) * 1e3
    steps = {"warm-up": warmup, "learning": updates}
    per_step = {}
    for phase, pieces in run["pieces"].items():
        rows = {k: v["s"] / steps[phase] * 1e3 for k, v in pieces.items()}
        if "update (whole)" in rows:
            inner = sum(rows.get(k, 0.0) for k in NESTED)
            rows["update: network (forward, backward, Adam)"] = rows.pop("update (whole)") - inner
        rows["other (SB3 loop, callbacks, logging, snapshot)"] = other_ms
        per_step[phase] = rows
    cost = {phase: sum(rows.values()) for phase, rows in per_step.items()}
    projected_min = (warmup * cost["warm-up"] + (TOTAL - warmup) * cost["learning"]) / 6e4
    bound_min = TOTAL * (lower["update_ms"] + lower["action_ms"]) / 6e4
    return {
        "steps": warmup + updates,
        "total_s": run["total_s"],
        "learning_steps_per_s": 1e3 / cost["learning"],
        "ms_per_step": per_step,
        "ms_per_learning_step": cost["learning"],
        "projected_100k_min": projected_min,
        "bound": {**lower, "bound_100k_min": bound_min},
        "ratio_to_bound": projected_min / bound_min,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="RoadRunnerNoFrameskip-v4")
    parser.add_argument("--warmup", type=int, default=1600, help="the preset's replay start")
    parser.add_argument("--updates", type=int, default=1500, help="steps after the warm-up")
    parser.add_argument("--networks", default="der,nature", help="comma-separated, of der,nature")
    parser.add_argument("--repeats", type=int, default=3, help="repeats of the bound's loops")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=RESULTS, help=f"(default {RESULTS})")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)  # as seerl train: one torch thread per run
    networks = [n.strip() for n in args.networks.split(",") if n.strip()]
    unknown = set(networks) - set(NETWORKS)
    if unknown:
        parser.error(f"unknown networks {sorted(unknown)}; choose from {sorted(NETWORKS)}")
    for key, (owner, name) in PIECES.items():
        _wrap(owner, name, key)
    results = {}
    for network in networks:
        print(f"{network}: bound ...", file=sys.stderr, flush=True)
        lower = bound(args.env, network, args.repeats, args.seed)
        print(f"{network}: real run of {args.warmup + args.updates} steps ...", file=sys.stderr,
              flush=True)  # fmt: skip
        run = real_run(args.env, network, args.warmup, args.updates, args.seed)
        results[network] = {**summarise(run, args.warmup, args.updates, lower), "raw": run}
    doc = {
        "benchmark": "train_der",
        "machine": {
            "python": platform.python_version(),
            "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(),
        },
        "case": {
            "env": args.env,
            "warmup": args.warmup,
            "updates": args.updates,
            "seed": args.seed,
            "total": TOTAL,
        },
        "command": "python benchmarks/train_der.py " + " ".join(argv or sys.argv[1:]),
        "networks": results,
    }
    if "der" in results and "nature" in results:
        doc["nature_over_der_per_learning_step"] = (
            results["nature"]["ms_per_learning_step"] / results["der"]["ms_per_learning_step"]
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"\n{args.env}: {args.warmup} warm-up steps + {args.updates} with one update each")
    print("\n".join(der_tables(doc)))
    for name, r in results.items():
        for phase, rows in r["ms_per_step"].items():
            print(f"\nwhere a {phase} step's time goes ({name}, ms per env step):")
            for key, ms in sorted(rows.items(), key=lambda kv: -kv[1]):
                print(f"  {key:48s} {ms:7.3f}")
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
