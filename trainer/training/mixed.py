"""Baseline B2 (``--baseline mixed --algos a2c:2,acer:2,acktr:1``): independent runs of several
base learners, one run directory, one bundle (the paper's Sec. 5 baselines; docs/baselines.md).

The mix ``ALGO:COUNT[,ALGO:COUNT...]`` expands, in the order written, into M = sum of the counts
members (``a2c:2,acer:1`` -> a2c, a2c, acer). The total budget T is split as for B1: member k
(k = 1..M) trains the env steps of cycle k, ``ends[k-1] - ends[k-2]`` with ``ends[k] = k * c``,
c = ceil(T/M) (the last one ends at T), at its own preset's usual constant rate, from its own
seed, drawn from a branch of ``SeedSequence(seed)`` that B1's members do not use
(``trainer.seeds.mixed_member_seeds``), so two run seeds never share a member and B2 never
repeats B1's. Member k
becomes snapshot k (``snapshots/cycle-k``, its ``snapshot.json`` naming its ``algo``), so
selection and export see one run whose snapshots each load with their own learner class. The
loop over members is B1's (:func:`trainer.training.members.train_members`, with :func:`mixed_member`).

Settings (``--config`` / ``--set``): a top-level key applies to every member (``reservoir_size``,
``policy_kwargs.net_arch``, ...); a table named after a learner of the mix applies to that learner
alone and wins (``--set acer.replay_start=100``, or ``[acer]`` in the TOML file). The per-member
rate comes from the presets (``--set a2c.alpha0=...``), never from one ``--alpha0``: the learners'
rates differ by orders of magnitude (ACKTR's K-FAC step 0.25, A2C's 7e-4).

Transitions for selection: ONE reservoir (K transitions, seeded with the run seed) is offered every
env step of every member's training, in member order, so the sample is uniform over the whole
run's T steps, as for the other baselines (not a concatenation of per-member samples). It is saved
with every snapshot, so a resumed run samples exactly as an uninterrupted one.

Resume: a member's model is saved only when it finishes, so an interrupted run keeps the finished
members and trains the member it was on again from its start (at most one member's work is lost).
"""

from __future__ import annotations

from dataclasses import dataclass

from seerl.envspec import make_env
from trainer.config import INDEPENDENT, MIXED, TrainConfig, TrainRequest
from trainer.envs import default_env_spec, env_family
from trainer.learners.registry import LEARNERS, check_algo_fits, get_algo
from trainer.presets.resolve import merge
from trainer.seeds import mixed_member_seeds
from trainer.training.learner_config import resolve_learner_config
from trainer.training.learning import cycle_ends
from trainer.training.members import Member, final_rate

ALGOS_EXAMPLE = "a2c:2,acer:2,acktr:1"
RUN_KEYS = ("reservoir_size",)  # settings of the whole run, not of one member


@dataclass(frozen=True)
class MixEntry:
    """One ``ALGO:COUNT`` of ``--algos``."""

    algo: str  # key of trainer.learners.registry.LEARNERS
    count: int  # members of this learner, >= 1


def parse_algos(text: str) -> list[MixEntry]:
    """``"a2c:2,acer:2,acktr:1"`` -> entries, validated (known learner, count >= 1, no repeats).

    A count may be left out (``a2c,acer`` = one of each).
    """
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"--algos expects ALGO:COUNT[,ALGO:COUNT...], e.g. {ALGOS_EXAMPLE}")
    entries: list[MixEntry] = []
    for part in text.split(","):
        name, sep, count_text = part.strip().partition(":")
        name = name.strip().lower()
        if not name:
            raise ValueError(
                f"--algos {text!r}: empty entry; expected ALGO:COUNT[,ALGO:COUNT...], "
                f"e.g. {ALGOS_EXAMPLE}"
            )
        if name not in LEARNERS:
            raise ValueError(f"--algos: unknown algorithm {name!r}; choose from {sorted(LEARNERS)}")
        try:
            count = int(count_text) if sep else 1
        except ValueError:
            raise ValueError(
                f"--algos: the count of {name!r} must be an integer >= 1, got {count_text!r}"
            ) from None
        if count < 1:
            raise ValueError(f"--algos: the count of {name!r} must be >= 1, got {count}")
        if any(e.algo == name for e in entries):
            raise ValueError(
                f"--algos: {name!r} appears twice; give each learner once with its count"
            )
        entries.append(MixEntry(name, count))
    return entries


def format_algos(entries: list[MixEntry]) -> str:
    """The canonical spelling of a mix: ``a2c:2,acer:2,acktr:1``."""
    return ",".join(f"{e.algo}:{e.count}" for e in entries)


def member_algos(entries: list[MixEntry]) -> list[str]:
    """The learner of each member, in member order."""
    return [e.algo for e in entries for _ in range(e.count)]


def split_mixed_settings(settings: dict, algos: list[str]) -> tuple[dict, dict[str, dict]]:
    """(settings for every member, {learner: its own table}) from --config / --set."""
    shared, own = {}, {}
    for key, value in settings.items():
        if key in LEARNERS:
            if key not in algos:
                mix = ", ".join(dict.fromkeys(algos))
                raise ValueError(f"settings for {key!r}, which is not in --algos ({mix})")
            if not isinstance(value, dict):
                raise ValueError(
                    f"settings {key!r} must be a table of {key}'s settings (--set {key}.KEY=VALUE)"
                )
            stray = sorted(set(value) & set(RUN_KEYS))
            if stray:
                raise ValueError(
                    f"{stray} belong to the whole run (its one reservoir), not to {key!r}: "
                    "set them at the top level"
                )
            own[key] = value
        else:
            shared[key] = value
    return shared, own


def resolve_mixed_config(request: TrainRequest) -> TrainConfig:
    """The TrainConfig of a B2 run; every bad argument fails here, before anything is written.

    Each member's own config (its preset, budget and seed) is resolved with
    :func:`trainer.training.learner_config.resolve_learner_config` and kept in ``member_configs``.
    The request's ``settings`` and ``layers`` merge into one table, which
    :func:`split_mixed_settings` splits into the shared settings and each learner's own.
    """
    algos, algo, timesteps = request.algos, request.algo, request.timesteps
    cycles, members, seed, n_envs = request.cycles, request.members, request.seed, request.n_envs
    merged = dict(request.settings or {})
    for _source, layer in request.layers:  # --config then --set: each member resolves its own
        merged = merge(merged, layer)
    if algos is None:
        raise ValueError(f"--baseline mixed needs --algos, e.g. --algos {ALGOS_EXAMPLE}")
    if algo not in (None, "mixed"):
        raise ValueError(f"--baseline mixed takes its learners from --algos; drop --algo {algo}")
    if request.alpha0 is not None:
        raise ValueError(
            "--alpha0 does not apply to --baseline mixed: each member keeps its preset's rate "
            "(set one learner's with --set ALGO.alpha0=...)"
        )
    entries = parse_algos(algos)
    names = member_algos(entries)
    m_total = len(names)
    if cycles is not None and cycles != m_total:
        raise ValueError(
            f"--cycles {cycles} does not match --algos {format_algos(entries)}, which makes "
            f"{m_total} members (one snapshot each); leave --cycles out"
        )
    if timesteps < m_total:
        raise ValueError(
            f"--timesteps {timesteps} cannot be split over the {m_total} members of --algos"
        )
    members = min(3, m_total) if members is None else int(members)
    if members < 1 or members > m_total:
        raise ValueError(
            f"--members must be in [1, {m_total}] (the members of --algos), got {members}"
        )
    shared, own = split_mixed_settings(merged, names)
    env_id = request.env_id
    env = make_env(default_env_spec(env_id, env_family(env_id)))
    try:
        for entry in entries:
            try:
                check_algo_fits(entry.algo, env.action_space)
            except ValueError as exc:
                raise ValueError(f"--algos: {exc}") from None
    finally:
        env.close()
    probe = TrainConfig(env_id=env_id, algo=names[0], timesteps=timesteps, cycles=m_total)
    ends = cycle_ends(probe)
    seeds = mixed_member_seeds(seed, m_total)
    configs: list[TrainConfig] = []
    for k, name in enumerate(names):
        budget = ends[k] - (ends[k - 1] if k else 0)
        member = TrainRequest(
            request.env_id, name, budget, cycles=1, members=1, seed=seeds[k], n_envs=n_envs,
            baseline=INDEPENDENT, selector="last-m", settings=merge(shared, own.get(name, {})),
            tensorboard=request.tensorboard, progress_bar=request.progress_bar,
        )  # fmt: skip
        try:
            configs.append(resolve_learner_config(member, cyclic_rate=False))
        except ValueError as exc:
            raise ValueError(f"--algos member {k + 1} ({name}, {budget} env steps): {exc}") from exc
    first = configs[0]
    reservoir_size = int(shared.get("reservoir_size", TrainConfig.reservoir_size))
    return TrainConfig(
        env_id=request.env_id,
        algo="mixed",
        timesteps=int(timesteps),
        cycles=m_total,
        alpha0=None,
        members=members,
        seed=int(seed),
        n_envs=n_envs,
        baseline=MIXED,
        selector=request.selector,
        env=first.env,
        family=first.family,
        reservoir_size=reservoir_size,
        logs_per_cycle=first.logs_per_cycle,
        tensorboard=request.tensorboard,
        progress_bar=request.progress_bar,
        algos=format_algos(entries),
        member_configs=[c.to_json() for c in configs],
    )


def member_config(config: TrainConfig, k: int) -> TrainConfig:
    """The config of member k (1-based) of a B2 run, with the run's display settings."""
    if not 1 <= k <= len(config.member_configs):
        raise ValueError(f"a mixed run has members 1..{len(config.member_configs)}, not {k}")
    member = TrainConfig.from_json(dict(config.member_configs[k - 1]))
    get_algo(member.algo)  # a config read back from disk still names a registered learner
    member.progress_bar = config.progress_bar
    member.tensorboard = config.tensorboard
    return member


def algorithm_manifest(config: TrainConfig) -> dict:
    """The bundle's top-level ``algorithm`` of a B2 run: ``name`` "mixed", the mix, and each
    member's learner, preset and budget (members carry their own ``algorithm`` too)."""
    members = [TrainConfig.from_json(dict(c)) for c in config.member_configs]
    return {
        "name": "mixed",
        "algos": config.algos,
        "members": [
            {
                "name": m.algo,
                "policy": m.policy,
                "hyperparameters": m.hyperparameters,
                "alpha0": m.alpha0,
                "timesteps": m.timesteps,
                "seed": m.seed,
                "n_envs": m.n_envs,
                "normalize": m.normalize,
            }
            for m in members
        ],
        "timesteps": config.timesteps,
        "cycles": config.cycles,
        "baseline": config.baseline,
        "seed": config.seed,
        "seerl_version": config.seerl_version,
    }


def mixed_member(config: TrainConfig, k: int) -> Member:
    """Member k of a B2 run for :func:`trainer.training.members.train_members`: its own learner, preset
    and seed (resolved with the config); its record names its learner and, as B1's, keeps the
    rate its learner ended at.
    """
    member = member_config(config, k)
    return Member(
        config=member,
        seed=member.seed,
        record_lr=final_rate,
        fields={"algo": member.algo},
    )
