"""The served ensemble: a verified bundle, its stacked forward and everything a request needs.

One object answers ``POST /act`` in the server (``server.runtime``), in the clients' in-process
mode (``clients.local.LocalEnsemble``) and in the trainer's evaluation
(``trainer.snapshots.measure.evaluate_bundle``), so the three give the same actions on the same seeds.

A request's strategy, members and params are resolved once (:meth:`ServedEnsemble.resolve`,
one :class:`~seerl.resolved.ResolvedRequest`: the strategy's record, its checked params, the rows
of the stack); the forward and the aggregation are separate steps that take it as it is
(:meth:`ServedEnsemble.forward` of its rows, :meth:`ServedEnsemble.combine`): the server's
micro-batcher runs ONE forward over the observations of many requests, splits the rows back
(``MemberOutputs.rows``) and combines each request with its own resolved request and seed.
:meth:`ServedEnsemble.act_batch` does all three for one caller.

The default strategy follows one rule (:func:`resolve_default_strategy`):

1. an explicit ``strategy`` given at load time must fit the action kind, or the load fails with a
   ``ValueError`` naming the valid ones;
2. otherwise the manifest's ``default_strategy`` when it fits the action kind;
3. otherwise the first strategy of the action kind, with the reason in
   ``ServedEnsemble.default_strategy_note`` (the server logs it).

The default answer (a request that names neither ``strategy`` nor ``members``) is the bundle's
decision (``trainer.selection.decision``, docs/selection.md): the winning strategy over the winning members,
which may be one member alone (a snapshot, or the weight average of several). A request that names
a strategy but no members aggregates the *ensemble members* (the selected ones that are loaded; all
loaded snapshots when the bundle is served with ``members="all"`` or an explicit list); a request that
names members and no strategy combines them with the default strategy. An explicit ``strategy``
at load time replaces the decision: that strategy over the ensemble members.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from seerl.act_contract import ActOptions, act_options
from seerl.bundle import FORMAT_VERSION, Bundle, load_bundle, member_algorithm
from seerl.combine import Combined, MemberOutputs, combine, member_outputs
from seerl.default_answer import (
    decision_summary,
    resolve_default_members,
    resolve_default_strategy,
)
from seerl.ensemble import StackedEnsemble, action_kind
from seerl.resolved import ResolvedRequest
from seerl.spaces import BoxSpace, Space, check_observations
from seerl.strategies import STRATEGIES, Strategy, strategies_for
from seerl.strategies.checks import check_bounds, check_weights

if TYPE_CHECKING:
    from typing import Unpack  # Python 3.11; only an annotation here, so 3.10 imports the module

_RECORD_KEYS = ("index", "cycle", "step", "weight", "selected", "kind", "averages")
MAX_STACKS = 64  # member sets whose stacks a served ensemble keeps
Rows = Sequence[int] | np.ndarray  # rows of the member stack, in the order a request names them


@dataclass(frozen=True)
class ActResult:
    """The answer to one observation."""

    action: np.ndarray  # action_shape float32, or a 0-d int64 for discrete actions
    strategy: str
    members: list[int]  # the snapshot indices that were aggregated
    agreement: float  # in [0, 1], see docs/architecture.md
    member_actions: np.ndarray | None  # (m, *action_shape) when return_members was asked
    bundle: str  # the bundle id that answered
    candidate: str | None = None  # the server's strategy auto: the candidate serving the episode
    episode: str | None = None  # ... and the episode


@dataclass(frozen=True)
class ActBatchResult:
    """The answer to a batch of N observations (what ``POST /act`` returns)."""

    actions: np.ndarray  # (N,) int64 or (N, *action_shape) float32
    strategy: str
    members: list[int]  # snapshot indices that were aggregated
    agreement: np.ndarray  # (N,) float64 in [0, 1]
    member_actions: np.ndarray | None  # (m, N, ...) when asked
    bundle: str  # the bundle id that answered
    candidate: str | None = None  # the server's strategy auto: the candidate serving the episode
    episode: str | None = None  # ... and the episode

    def single(self) -> ActResult:
        """The answer to a batch of one observation, without the batch axis."""
        if len(self.actions) != 1:
            raise ValueError(f"single() needs a batch of 1 observation, got {len(self.actions)}")
        return ActResult(
            action=self.actions[0, ...],
            strategy=self.strategy,
            members=self.members,
            agreement=float(self.agreement[0]),
            member_actions=None if self.member_actions is None else self.member_actions[:, 0],
            bundle=self.bundle,
            candidate=self.candidate,
            episode=self.episode,
        )


def compact_space(space: dict) -> dict:
    """A space's JSON; more than 64 equal bounds (an image's 28k) become one number.

    ``seerl.spaces.space_from_json`` broadcasts a single bound to the shape, so it reads both forms.
    """
    out = dict(space)
    for key in ("low", "high"):
        values = out.get(key)
        if isinstance(values, list) and len(values) > 64 and all(v == values[0] for v in values):
            out[key] = values[0]
    return out


@dataclass(frozen=True, eq=False)
class ServedEnsemble:
    """A verified bundle with its stacked ensemble; immutable once built, safe to share."""

    bundle: Bundle
    ensemble: StackedEnsemble
    kind: str  # "discrete" | "continuous"
    member_indices: tuple[int, ...]  # snapshot indices, in stack order
    position: dict[int, int]  # snapshot index -> row of the stack
    weights: np.ndarray  # (m,) selection weights from the manifest, float64 >= 0 (checked once)
    low: np.ndarray | None  # action bounds (action_shape), continuous only
    high: np.ndarray | None
    strategies: tuple[str, ...]  # strategies valid for the action space
    default_strategy: str
    default_strategy_note: str | None = None  # why the manifest's default was not used
    flat_bounds: tuple[np.ndarray, np.ndarray] | None = None  # check_bounds(low, high), once
    # what a request with no `members` aggregates (snapshot indices, in stack order)
    ensemble_members: tuple[int, ...] = ()
    # the decision's members: what a request naming neither strategy nor members answers with
    default_members: tuple[int, ...] | None = None
    # rows of the stack -> the stack of those members alone, built on first use (see stack())
    _stacks: dict[tuple[int, ...], Any] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    @classmethod
    def load(
        cls,
        path: str | os.PathLike,
        members: str | Iterable[int] = "selected",
        strategy: str | None = None,
    ) -> ServedEnsemble:
        """Load and verify the bundle at ``path`` (``seerl.bundle.load_bundle``) and serve it.

        ``members``: "selected" (the selection's members, and the decision's when it chose
        another), "all" or snapshot indices. ``strategy``: the default strategy (see the module's
        rule). Raises ``BundleError``/``ValueError`` saying what is wrong.
        """
        bundle = load_bundle(path, members)
        return cls.from_bundle(bundle, strategy=strategy, selected_only=members == "selected")

    @classmethod
    def from_bundle(
        cls, bundle: Bundle, strategy: str | None = None, *, selected_only: bool = True
    ) -> ServedEnsemble:
        """Serve an already loaded bundle (builds its stacked ensemble).

        ``selected_only``: the ensemble members are the loaded members the selection chose (all
        loaded snapshots when none is marked); False: every loaded snapshot (a weight-average
        member is aggregated only when a request names it).
        """
        kind = action_kind(bundle.action_space)
        default, note = resolve_default_strategy(
            kind, bundle.manifest.get("default_strategy"), strategy
        )
        loaded = tuple(bundle.member_indices)
        chosen = tuple(int(r["index"]) for r in bundle.members if r.get("selected"))
        # a weight-average member is aggregated only when asked for by index
        snapshots = tuple(
            int(r["index"]) for r in bundle.members if r.get("kind", "snapshot") == "snapshot"
        )
        ensemble_members = chosen if selected_only and chosen else (snapshots or loaded)
        default_members, members_note = resolve_default_members(
            bundle.manifest.get("default_members"), loaded, explicit_strategy=strategy is not None
        )
        note = "; ".join(n for n in (note, members_note) if n) or None
        low = high = None
        if isinstance(bundle.action_space, BoxSpace):
            low, high = bundle.action_space.low, bundle.action_space.high
        return cls(
            bundle=bundle,
            ensemble=bundle.ensemble(),
            kind=kind,
            member_indices=tuple(bundle.member_indices),
            position={idx: k for k, idx in enumerate(bundle.member_indices)},
            weights=check_weights(bundle.weights, len(loaded)),  # type: ignore[arg-type]
            low=low,
            high=high,
            strategies=tuple(strategies_for(kind)),
            default_strategy=default,
            default_strategy_note=note,
            flat_bounds=None if low is None else check_bounds(low, high, tuple(low.shape)),
            ensemble_members=ensemble_members,
            default_members=default_members,
        )

    @property
    def id(self) -> str:
        return self.bundle.id

    @property
    def observation_space(self) -> Space:
        return self.bundle.observation_space

    @property
    def action_space(self) -> Space:
        return self.bundle.action_space

    @property
    def heads(self) -> tuple[str, ...]:
        """Each loaded member's head type (a format-2 bundle may mix them)."""
        return self.ensemble.heads

    def forward(self, obs: np.ndarray, rows: Rows | None = None) -> MemberOutputs:
        """obs (N, *obs_shape), validated -> the outputs of the members at ``rows`` of the stack,
        in that order (None: every loaded member). Only those members run: an answer from k of
        the n loaded members costs a forward of k (:meth:`stack`). Thread-safe."""
        return member_outputs(self.stack(rows), obs)

    def stack_key(self, rows: Rows | None) -> tuple[int, ...] | None:
        """``rows`` as the key of their stack; None for every loaded member in stack order."""
        if rows is None:
            return None
        key = tuple(int(r) for r in rows)
        return None if key == tuple(range(len(self.member_indices))) else key

    def stack(self, rows: Rows | None) -> StackedEnsemble:
        """The stacked forward of the members at ``rows`` alone (the whole stack for None or
        every row in order). One stack per member set, built once and kept (up to
        ``MAX_STACKS``): the decision plays each candidate through the stack of its members, as
        the server answers it, so the default answer's actions are bitwise the measured ones
        (a stack of other members beside them may round a matmul's last bits differently)."""
        key = self.stack_key(rows)
        if key is None:
            return self.ensemble
        stack = self._stacks.get(key)
        if stack is None:
            if len(self._stacks) >= MAX_STACKS:
                self._stacks.clear()  # requests naming many member sets: start over
            stack = self._stacks[key] = self.ensemble.subset(list(key))
        return stack

    def strategy(self, name: str | None) -> Strategy:
        """The record of strategy ``name`` (the default's when None), looked up once; ValueError
        naming the valid ones for a name that is unknown or does not fit the action kind."""
        record = STRATEGIES.get(self.default_strategy if name is None else name)
        if record is None:
            raise ValueError(
                f"unknown strategy {name!r}; valid for this {self.kind} action space: "
                f"{list(self.strategies)}"
            )
        if record.name not in self.strategies:
            raise ValueError(
                f"strategy {name!r} does not fit this bundle's {self.kind} action space; "
                f"choose from {list(self.strategies)}"
            )
        return record

    def resolve(
        self,
        strategy: str | None,
        members: Sequence[int] | None,
        params: Mapping[str, Any] | None = None,
    ) -> ResolvedRequest:
        """A request's strategy, members and params, resolved once by the module's rule:
        neither strategy nor members is the default answer (the decision). ValueError naming
        the valid ones for an unknown or unfit strategy, unknown, repeated or no members; a
        ``seerl.strategies.ParamsError`` (a ValueError) for params the strategy refuses."""
        if strategy is None and members is None and self.default_members is not None:
            members = self.default_members
        record = self.strategy(strategy)
        rows, used = self.rows(members)
        return ResolvedRequest(record, record.resolve_params(params), rows, used)

    def rows(self, members: Sequence[int] | None) -> tuple[np.ndarray, list[int]]:
        """Snapshot indices (None: the ensemble members) -> (rows of the stack, the indices)."""
        loaded = list(self.member_indices)
        if members is None:
            members = self.ensemble_members or loaded
            return np.array([self.position[i] for i in members]), [int(i) for i in members]
        members = list(members)
        if not members:
            raise ValueError(f"members must not be empty; loaded members: {loaded}")
        if len(set(members)) != len(members):
            raise ValueError(f"members must not repeat, got {members}; loaded: {loaded}")
        unknown = [i for i in members if i not in self.position]
        if unknown:
            raise ValueError(f"unknown members {unknown}; this server has loaded members {loaded}")
        return np.array([self.position[i] for i in members]), [int(i) for i in members]

    def combine(
        self,
        out: MemberOutputs,
        request: ResolvedRequest,
        *,
        deterministic: bool = True,
        seed: int | None = None,
        row_seeds: Sequence[int] | None = None,
    ) -> Combined:
        """Aggregate the members of ``request`` (:meth:`resolve`) with its strategy and params
        (``seerl.combine.combine``); ``out`` is their forward, ``forward(obs, request.rows)``."""
        rows = request.rows
        if out.action.shape[0] != len(rows):
            raise ValueError(
                f"out holds {out.action.shape[0]} members' outputs, rows names {len(rows)}: "
                "combine takes the forward of exactly those rows (forward(obs, rows))"
            )
        heads = self.ensemble.heads
        return combine(
            out,
            kind=self.kind,
            head=tuple(heads[int(r)] for r in rows),
            action_shape=tuple(self.action_space.shape),
            rows=np.arange(len(rows)),
            strategy=request.strategy,
            params=request.params,
            weights=self.weights[rows],  # checked at load
            low=self.low,
            high=self.high,
            deterministic=deterministic,
            seed=seed,
            checked_bounds=self.flat_bounds,
            row_seeds=row_seeds,
        )

    def act_batch(self, observations: Any, **opts: Unpack[ActOptions]) -> ActBatchResult:
        """The ensemble's actions for a batch (N, *obs_shape); options as ``POST /act``.

        Raises ``ValueError`` saying what was expected for anything that does not fit, and
        ``TypeError`` for an option that does not exist (:func:`act_options`).
        """
        options = act_options(opts)
        request = self.resolve(options["strategy"], options["members"], options["params"])
        obs = check_observations(observations, self.observation_space, batched=True)
        actions, agreement, member_actions = self.combine(
            self.forward(obs, request.rows),
            request,
            deterministic=options["deterministic"],
            seed=options["seed"],
        )
        return ActBatchResult(
            actions=actions.astype(np.int64 if self.kind == "discrete" else np.float32),
            strategy=request.name,
            members=request.members,
            agreement=np.asarray(agreement, dtype=np.float64),
            member_actions=member_actions if options["return_members"] else None,
            bundle=self.id,
        )

    def act(self, observation: Any, **opts: Unpack[ActOptions]) -> ActResult:
        """One observation (no batch axis); the options of :meth:`act_batch`."""
        # Checked as one observation first, so a batch passed here is told to use act_batch.
        check_observations(observation, self.observation_space, batched=False)
        return self.act_batch(np.asarray(observation)[None], **opts).single()

    def info(self) -> dict[str, Any]:
        """What ``GET /info`` answers (less the server's limits), plus ``all_members``: every
        member record of the manifest, loaded or not (the last snapshot is one of them)."""
        manifest = self.bundle.manifest
        env = manifest.get("env", {})
        specs = self.bundle.specs
        return {
            "bundle": self.id,
            "format_version": int(manifest.get("format_version", FORMAT_VERSION)),
            "env": {
                "id": env.get("id"),
                "kwargs": env.get("kwargs", {}),
                "wrappers": env.get("wrappers", []),
            },
            "observation_space": compact_space(manifest["observation_space"]),
            "action_space": compact_space(manifest["action_space"]),
            "algorithm": manifest.get("algorithm", {}),
            # the spec the loaded members share; None for a mixed bundle
            "policy": specs[0].to_json() if all(s == specs[0] for s in specs) else None,
            "members": [
                {
                    "index": int(r["index"]),
                    "cycle": r.get("cycle"),
                    "step": r.get("step"),
                    "weight": float(r.get("weight", 0.0)),
                    "train_return": r.get("train_return"),
                    "selected": bool(r.get("selected", False)),
                    "algorithm": member_algorithm(manifest, r),
                    "policy": spec.to_json(),
                    "source": r.get("source") if isinstance(r.get("source"), dict) else None,
                    "kind": r.get("kind", "snapshot"),
                    "averages": r.get("averages"),
                    "measured_return": r.get("measured_return"),
                }
                for r, spec in zip(self.bundle.members, specs, strict=True)
            ],
            "all_members": [{k: r.get(k) for k in _RECORD_KEYS} for r in manifest["members"]],
            "bundle_members": len(manifest["members"]),
            "strategies": [
                {
                    "name": name,
                    "description": STRATEGIES[name].description,
                    "params": STRATEGIES[name].defaults,
                }
                for name in self.strategies
            ],
            "default_strategy": self.default_strategy,
            "default_members": None if self.default_members is None else list(self.default_members),
            "ensemble_members": list(self.ensemble_members),
            "decision": decision_summary(manifest.get("decision")),
        }
