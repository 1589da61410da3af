"""``seerl experiment GRID.toml``: a grid of trainings and evaluations, locally or as Ray tasks.

A grid is envs x algorithms x seeds x methods (:data:`METHODS`: SEERL, the plain learner, B1, B2,
B3 and B3's cyclic-rate ablation). Every run trains into its own directory under ``--out``, writes its
bundle, evaluates it in-process (:func:`trainer.snapshots.measure.evaluate_bundle`) and, last, writes
``done.json`` atomically; a run with that marker is skipped, so an interrupted grid resumes where it
stopped (an unfinished run continues from its last snapshot). A method that only differs from
another after training (``seerl-paper`` beside ``seerl``) takes that run's finished snapshots
instead of training them again (:mod:`trainer.experiments.shared_training`). With ``--ray`` each run is a Ray task
with one CPU (on a local Ray, or the cluster at ``--address``); without it the same runs go one
after another in this process (scheduling: :mod:`trainer.experiments.runner`). At the end ``summary.json`` and ``summary.md`` give, per env /
algorithm / method, the mean ± std over seeds of each run's mean evaluation return.

Grid file (see ``experiments/grids/tiny.toml``)::

    envs = ["CartPole-v1"]
    algos = ["ppo"]
    seeds = [0, 1]
    methods = ["seerl", "plain"]
    [train]          # seerl train's arguments: timesteps, cycles, members, n_envs, alpha0, selector
    timesteps = 4096
    [eval]           # episodes, seed, strategy, max_episode_steps
    episodes = 5
    [settings]       # preset overrides for every algorithm (keys as seerl train --set)
    [algo_settings.ppo]  # ... for one algorithm (wins over [settings])
    n_steps = 256

Method ``b2`` (B2, ``seerl train --baseline mixed``) trains several learners into one run; its mix
is the grid key ``[train] algos = "a2c:2,acer:2,acktr:1"`` (required with ``b2``, refused
without it). A b2 run is one cell per env and seed (named ``ENV__mixed__b2__seedS``), whatever
the grid's ``algos`` list (which may be left out when b2 is the only method); its M is the sum
of the counts (``cycles`` and ``alpha0`` apply to the other methods: each member keeps its
preset's rate), and ``[algo_settings.X]`` applies to its X members.
"""

from __future__ import annotations

import gc
import json
import os
import shutil
import statistics
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import tomllib

from seerl.atomic import write_json_atomic
from seerl.lr_schedule import with_alpha0
from trainer.config import (
    CYCLIC_GRADIENT_NOISE,
    INDEPENDENT,
    MIXED,
    RANDOM_PERTURBATION,
    SEERL,
    TrainRequest,
)
from trainer.experiments.shared_training import can_share, derive_run

DONE = "done.json"  # the marker of a finished run: its result, written last and atomically
SUMMARY = "summary"  # summary.json + summary.md in --out


@dataclass(frozen=True)
class Method:
    """How one grid method maps onto ``seerl train``."""

    baseline: str  # a name of trainer.training.baselines.BASELINES
    single: bool  # one run of T steps, one member: the learner alone, its final policy
    help: str
    # seerl train's settings this method fixes whatever [train] says (a protocol of its own)
    protocol: dict[str, Any] = field(default_factory=dict)
    # a method whose finished run of the same cell trains exactly this one's snapshots: this
    # run takes them instead of training again (trainer.experiments.shared_training)
    shares_training: str | None = None

    @property
    def several_learners(self) -> bool:
        """Its baseline trains several learners from ``[train] algos`` (B2): one cell per env
        and seed, M and the rates from the mix."""
        from trainer.training.baselines import get_baseline

        return get_baseline(self.baseline).several_learners


METHODS: dict[str, Method] = {
    "seerl": Method(SEERL, False, "cyclic cosine LR (Eq. 1), M snapshots, selection of m"),
    "seerl-paper": Method(
        SEERL,
        False,
        "SEERL by the paper's own protocol: the QP of Eq. 8 selects m, no snapshot is measured "
        "and nothing decided (no env interaction beyond T): the default strategy over the m",
        protocol={
            "selector": "qp",
            "eval_episodes": 0,
            "decide_episodes": 0,
            "confirm_episodes": 0,
        },
        shares_training="seerl",
    ),
    "plain": Method(
        INDEPENDENT, True, "the base learner alone for T steps at its usual rate schedule"
    ),
    "b1": Method(INDEPENDENT, False, "B1: M independent learners of T/M steps, selection of m"),
    "b2": Method(
        MIXED, False, "B2: independent runs of several learners ([train] algos), selection of m"
    ),
    "b3": Method(
        RANDOM_PERTURBATION,
        False,
        "B3: constant LR, parameters + Gaussian noise every c steps, snapshot per interval",
    ),
    "b3-cyclic": Method(
        CYCLIC_GRADIENT_NOISE,
        False,
        "ablation: cyclic LR with random gradients each cycle start",
    ),
}

TRAIN_KEYS = {
    "timesteps", "cycles", "members", "n_envs", "alpha0", "selector", "algos", "eval_episodes",
    "decide_episodes", "confirm_episodes",
}  # fmt: skip
MIXED_ALGO = "mixed"  # the algo of a b2 cell
EVAL_KEYS = {"episodes", "seed", "strategy", "max_episode_steps"}
GRID_KEYS = {"envs", "algos", "seeds", "methods", "train", "eval", "settings", "algo_settings"}


@dataclass(frozen=True)
class RunSpec:
    """One cell of the grid: everything a worker needs, picklable and JSON-able."""

    env_id: str
    algo: str
    method: str
    seed: int
    timesteps: int
    cycles: int = 5  # M for seerl/b1/b3/b3-cyclic; plain always trains one cycle
    members: int | None = None  # m; default min(3, cycles), as seerl train
    n_envs: int | None = None
    alpha0: float | None = None
    selector: str = "eval-return"  # as seerl train; a plain run keeps its one policy
    eval_episodes: int | None = None  # None: seerl train's defaults (the env family's)
    decide_episodes: int | None = None
    confirm_episodes: int | None = None
    settings: dict = field(default_factory=dict)  # preset overrides (--set)
    episodes: int = 10  # evaluation episodes of the bundle
    eval_seed: int = 10_000  # first evaluation reset seed (disjoint from training seeds)
    strategy: str | None = None  # evaluation strategy; None: the bundle's default
    max_episode_steps: int | None = None
    algos: str | None = None  # b2: the member mix, e.g. "a2c:2,acer:2,acktr:1"

    @property
    def name(self) -> str:
        """The run's directory name: unique in the grid, safe as a path."""
        env = self.env_id.replace("/", "_")
        return f"{env}__{self.algo}__{self.method}__seed{self.seed}"

    def train_request(self) -> TrainRequest:
        """What the run asks of :func:`trainer.training.train.resolve_config`."""
        method = METHODS[self.method]
        single = method.single
        if method.several_learners:  # B2: M and the rates come from the mix
            return TrainRequest(
                self.env_id, self.algo, self.timesteps, members=self.members, seed=self.seed,
                n_envs=self.n_envs, baseline=method.baseline, selector=self.selector,
                eval_episodes=self.eval_episodes, decide_episodes=self.decide_episodes,
                confirm_episodes=self.confirm_episodes, settings=self.settings,
                progress_bar=False, algos=self.algos,
            )  # fmt: skip
        request = TrainRequest(
            self.env_id, self.algo, self.timesteps,
            cycles=1 if single else self.cycles,
            members=1 if single else self.members or min(3, self.cycles),
            alpha0=self.alpha0, seed=self.seed, n_envs=self.n_envs, baseline=method.baseline,
            selector="last-m" if single else self.selector,
            eval_episodes=self.eval_episodes, decide_episodes=self.decide_episodes,
            confirm_episodes=self.confirm_episodes, settings=self.settings, progress_bar=False,
        )  # fmt: skip
        return replace(request, **method.protocol)  # the method's own protocol, whatever [train]


@dataclass(frozen=True)
class Grid:
    runs: tuple[RunSpec, ...]
    source: str  # the grid file


def _list(table: dict, key: str, kind: type) -> list:
    value = table.get(key)
    if not isinstance(value, list) or not value or not all(isinstance(v, kind) for v in value):
        raise ValueError(
            f"grid: {key!r} must be a non-empty list of {kind.__name__}, got {value!r}"
        )
    return value


def load_grid(path: str | os.PathLike) -> Grid:
    """Read and validate a grid file; nothing is trained or written here."""
    from trainer.learners.registry import LEARNERS
    from trainer.training.mixed import member_algos, parse_algos

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"grid file {path}: no such file")
    try:
        table = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"grid file {path}: not valid TOML ({exc})") from exc
    unknown = sorted(set(table) - GRID_KEYS)
    if unknown:
        raise ValueError(f"grid: unknown keys {unknown}; known: {sorted(GRID_KEYS)}")
    seeds, methods = _list(table, "seeds", int), _list(table, "methods", str)
    envs = _list(table, "envs", str)
    several = [m for m in methods if m in METHODS and METHODS[m].several_learners]
    only_b2 = bool(several) and len(set(methods)) == len(set(several))
    algos = [] if only_b2 and "algos" not in table else _list(table, "algos", str)
    for algo in algos:
        if algo not in LEARNERS:
            raise ValueError(f"grid: unknown algorithm {algo!r}; choose from {sorted(LEARNERS)}")
    for method in methods:
        if method not in METHODS:
            raise ValueError(f"grid: unknown method {method!r}; choose from {sorted(METHODS)}")
    # grids written before alpha_0 had one name say lr_max
    train, evaluation = with_alpha0(table.get("train", {})), table.get("eval", {})
    for label, given, known in (("train", train, TRAIN_KEYS), ("eval", evaluation, EVAL_KEYS)):
        extra = sorted(set(given) - known)
        if extra:
            raise ValueError(f"grid: unknown [{label}] keys {extra}; known: {sorted(known)}")
    if "timesteps" not in train:
        raise ValueError("grid: [train] needs timesteps")
    mix: list[str] = []
    if several:
        if "algos" not in train:
            raise ValueError(
                'grid: method b2 needs its mix in [train], e.g. algos = "a2c:2,acer:2,acktr:1"'
            )
        try:
            mix = member_algos(parse_algos(train["algos"]))
        except ValueError as exc:
            raise ValueError(f"grid: [train] algos: {exc}") from None
    elif "algos" in train:
        raise ValueError("grid: [train] algos is the mix of method b2, which the grid does not run")
    per_algo = table.get("algo_settings", {})
    stray = sorted(set(per_algo) - set(algos) - set(mix))
    if stray:
        raise ValueError(f"grid: [algo_settings] names algorithms not in the grid: {stray}")
    eval_args = {("eval_seed" if k == "seed" else k): v for k, v in evaluation.items()}
    shared = table.get("settings", {})
    mixed_settings = {**shared, **{a: per_algo[a] for a in dict.fromkeys(mix) if a in per_algo}}
    runs = []
    for env in envs:
        for algo in algos:
            for method in methods:
                if METHODS[method].several_learners:
                    continue
                for seed in seeds:
                    runs.append(
                        RunSpec(
                            env_id=env,
                            algo=algo,
                            method=method,
                            seed=seed,
                            settings={**shared, **per_algo.get(algo, {})},
                            **train,
                            **eval_args,
                        )
                    )
        for method in dict.fromkeys(several):
            for seed in seeds:
                runs.append(
                    RunSpec(
                        env_id=env,
                        algo=MIXED_ALGO,
                        method=method,
                        seed=seed,
                        settings=mixed_settings,
                        **train,
                        **eval_args,
                    )
                )
    return Grid(tuple(runs), str(path))


def only_envs(grid: Grid, envs: list[str]) -> Grid:
    """The grid's runs on the named environments alone (each must be one of the grid's)."""
    known = list(dict.fromkeys(r.env_id for r in grid.runs))
    unknown = [e for e in envs if e not in known]
    if unknown:
        raise ValueError(
            f"--env {unknown[0]!r} is not in the grid {grid.source}; its envs: {known}"
        )
    return Grid(tuple(r for r in grid.runs if r.env_id in envs), grid.source)


def check_grid(grid: Grid) -> None:
    """Resolve every run's config once per (env, algo, method): bad grids fail before any run."""
    from trainer.training.train import resolve_config

    seen = set()
    for spec in grid.runs:
        key = (spec.env_id, spec.algo, spec.method)
        if key in seen:
            continue
        seen.add(key)
        try:
            resolve_config(spec.train_request())
        except ValueError as exc:
            raise ValueError(f"grid run {spec.name}: {exc}") from exc


def read_done(run_dir: Path) -> dict | None:
    """The result of a finished run, or None when it has not finished."""
    marker = run_dir / DONE
    return json.loads(marker.read_text()) if marker.is_file() else None


def _shared_training(spec: RunSpec, root: Path, config: Any) -> Path | None:
    """The finished run of ``spec``'s cell whose snapshots ``spec`` may take, or None (its
    method shares with none, that run has not finished, or it trained something else)."""
    method = METHODS[spec.method].shares_training
    if method is None:
        return None
    source = root.parent / replace(spec, method=method).name
    if read_done(source) is None or not (source / "config.json").is_file():
        return None
    source_config = json.loads((source / "config.json").read_text())
    return source if can_share(source_config, config.to_json()) else None


def run_one(spec: RunSpec, run_dir: str) -> dict:
    """Train, select, evaluate one run into ``run_dir``; the done marker goes last.

    Called in-process or as a Ray task (then on whichever node Ray picks: ``--out`` must be
    storage every node sees). Continues an unfinished run of the same config from its last
    snapshot; a directory of another config is replaced.
    """
    from trainer.config import CONFIG_FILE
    from trainer.selection.select import select_and_export
    from trainer.snapshots.measure import evaluate_bundle
    from trainer.training.train import resolve_config, train

    root = Path(run_dir)
    done = read_done(root)
    if done is not None:
        return done
    start = time.monotonic()
    config = resolve_config(spec.train_request())
    resume = False
    if (root / CONFIG_FILE).is_file():
        previous = json.loads((root / CONFIG_FILE).read_text())
        resume = previous == config.to_json()
        if not resume:
            shutil.rmtree(root)
    elif root.exists():
        shutil.rmtree(root)  # a run that died before writing its config
    shared = None if resume else _shared_training(spec, root, config)
    if shared is not None:
        derive_run(shared, root, config)
    else:
        train(config, root, resume=resume)
    bundle = select_and_export(
        root,
        members=config.members,
        selector=config.selector,
        out_dir=root / "bundle",
        progress=False,
    )
    returns = evaluate_bundle(
        bundle,
        episodes=spec.episodes,
        seed=spec.eval_seed,
        strategy=spec.strategy,
        max_episode_steps=spec.max_episode_steps,
    )
    manifest = json.loads((Path(bundle) / "manifest.json").read_text())
    result = {
        "run": spec.name,
        "spec": asdict(spec),
        "bundle": str(bundle),
        "bundle_id": manifest["bundle_id"],
        "members": [int(m["index"]) for m in manifest["members"] if m.get("selected")],
        "returns": returns,
        "mean_return": statistics.fmean(returns),
        "seconds": time.monotonic() - start,
        "resumed": resume,
        # the finished run whose snapshots this one took (None: it trained them itself)
        "training_from": None if shared is None else shared.name,
        "node": os.uname().nodename,
        "pid": os.getpid(),
    }
    write_json_atomic(root / DONE, result, allow_nan=True)
    # A learner, its envs and its callbacks reference each other: the run's model and replay
    # buffer (5.6 GB for Atari 100k) live on in those cycles until a full collection, and the
    # next run of a grid process would train beside them. Collect them now.
    gc.collect()
    return result
