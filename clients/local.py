"""The server's /act computed in-process from a bundle: same fused forward, same strategies.

:class:`LocalEnsemble` has the client's ``info()`` / ``act_batch()`` interface, so the evaluation
runner drives a bundle directory and a server the same way (``seerl evaluate --bundle``), and on
the same seeds both give the same actions. It uses only the core (``seerl.bundle``,
``seerl.ensemble``, ``seerl.strategies``): clients never import the server.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from clients.client import ActBatchResult, ActResult
from seerl.bundle import load_bundle
from seerl.combine import combine, member_outputs
from seerl.ensemble import action_kind
from seerl.spaces import BoxSpace, check_observations
from seerl.strategies import STRATEGIES, strategies_for


class LocalEnsemble:
    """A loaded bundle answering like ``POST /act``; ``members`` as ``seerl serve --members``."""

    def __init__(self, bundle_dir: str | os.PathLike, members: str | Iterable[int] = "selected"):
        self.bundle = load_bundle(bundle_dir, members=members)
        self.ensemble = self.bundle.ensemble()
        self.kind = action_kind(self.bundle.action_space)
        self.strategies = strategies_for(self.kind)
        default = self.bundle.manifest.get("default_strategy")
        self.default_strategy = default if default in self.strategies else self.strategies[0]
        self._position = {k: i for i, k in enumerate(self.bundle.member_indices)}

    def info(self) -> dict:
        """What ``GET /info`` answers for this bundle."""
        man = self.bundle.manifest
        specs = self.bundle.specs
        return {
            "bundle": self.bundle.id,
            "env": man["env"],
            "observation_space": man["observation_space"],
            "action_space": man["action_space"],
            "algorithm": man["algorithm"],
            "policy": specs[0].to_json() if all(s == specs[0] for s in specs) else None,
            "members": [
                {
                    **{k: r.get(k) for k in ("index", "cycle", "step", "weight", "selected")},
                    "algorithm": algorithm,
                    "policy": spec.to_json(),
                    "source": r.get("source") if isinstance(r.get("source"), dict) else None,
                }
                for r, algorithm, spec in zip(
                    self.bundle.members, self.bundle.algorithms, specs, strict=True
                )
            ],
            "all_members": [
                {k: r.get(k) for k in ("index", "cycle", "step", "weight", "selected")}
                for r in man["members"]
            ],
            "strategies": [
                {"name": s, "params": dict(STRATEGIES[s].params)} for s in self.strategies
            ],
            "default_strategy": self.default_strategy,
        }

    def _positions(self, members: Sequence[int] | None) -> list[int]:
        if members is None:
            return list(range(len(self._position)))
        unknown = [k for k in members if k not in self._position]
        if unknown or not members:
            raise ValueError(
                f"unknown members {list(members)}; loaded members are {sorted(self._position)}"
            )
        return [self._position[int(k)] for k in members]

    def act_batch(
        self,
        observations: Any,
        *,
        strategy: str | None = None,
        params: dict | None = None,
        members: Sequence[int] | None = None,
        deterministic: bool = True,
        seed: int | None = None,
        return_members: bool = False,
    ) -> ActBatchResult:
        """The ensemble's actions for a batch (N, *obs_shape); arguments as ``POST /act``."""
        name = strategy or self.default_strategy
        if name not in self.strategies:
            raise ValueError(
                f"strategy {name!r} does not fit {self.kind} actions; choose from {self.strategies}"
            )
        obs = check_observations(observations, self.bundle.observation_space, batched=True)
        positions = self._positions(members)
        space = self.bundle.action_space
        bounded = isinstance(space, BoxSpace)
        actions, agreement, member_actions = combine(
            member_outputs(self.ensemble, obs),
            kind=self.kind,
            head=self.ensemble.heads,
            action_shape=tuple(space.shape),
            rows=np.asarray(positions),
            strategy=name,
            weights=np.asarray(self.bundle.weights, dtype=np.float64)[positions],
            low=space.low if bounded else None,
            high=space.high if bounded else None,
            params=params,
            deterministic=deterministic,
            seed=seed,
        )
        return ActBatchResult(
            actions=actions.astype(np.int64 if self.kind == "discrete" else np.float32),
            strategy=name,
            members=[self.bundle.member_indices[i] for i in positions],
            agreement=np.asarray(agreement, dtype=np.float64),
            member_actions=member_actions if return_members else None,
            bundle=self.bundle.id,
        )

    def act(self, observation: Any, **opts: Any) -> ActResult:
        """One observation; the same options as :meth:`act_batch`."""
        # Checked as one observation first, so a batch passed here is told to use act_batch.
        check_observations(observation, self.bundle.observation_space, batched=False)
        batch = self.act_batch(np.asarray(observation)[None], **opts)
        return ActResult(
            action=batch.actions[0, ...],
            strategy=batch.strategy,
            members=batch.members,
            agreement=float(batch.agreement[0]),
            member_actions=None if batch.member_actions is None else batch.member_actions[:, 0],
            bundle=batch.bundle,
        )
