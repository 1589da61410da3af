"""The server's /act computed in-process from a bundle: same fused forward, same strategies.

:class:`LocalEnsemble` has the client's ``info()`` / ``act_batch()`` interface, so the evaluation
runner drives a bundle directory and a server the same way (``seerl evaluate --bundle``), and on
the same seeds both give the same actions. It is the core's :class:`seerl.served.ServedEnsemble`
(the object the server serves) with the client's result types: clients never import the server.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from typing import Any

from clients.client import ActBatchResult, ActResult
from seerl.bundle import Bundle
from seerl.ensemble import StackedEnsemble
from seerl.served import ServedEnsemble


class LocalEnsemble:
    """A loaded bundle answering like ``POST /act``; ``members`` as ``seerl serve --members``."""

    def __init__(self, bundle_dir: str | os.PathLike, members: str | Iterable[int] = "selected"):
        self.served = ServedEnsemble.load(bundle_dir, members=members)

    @property
    def bundle(self) -> Bundle:
        return self.served.bundle

    @property
    def ensemble(self) -> StackedEnsemble:
        return self.served.ensemble

    @property
    def kind(self) -> str:
        return self.served.kind

    @property
    def strategies(self) -> list[str]:
        return list(self.served.strategies)

    @property
    def default_strategy(self) -> str:
        return self.served.default_strategy

    def info(self) -> dict:
        """What ``GET /info`` answers for this bundle, plus ``all_members`` (every manifest
        member, loaded or not: the evaluation's last-snapshot reference needs them)."""
        return self.served.info()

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
        answer = self.served.act_batch(
            observations,
            strategy=strategy,
            params=params,
            members=members,
            deterministic=deterministic,
            seed=seed,
            return_members=return_members,
        )
        return ActBatchResult(
            actions=answer.actions,
            strategy=answer.strategy,
            members=answer.members,
            agreement=answer.agreement,
            member_actions=answer.member_actions,
            bundle=answer.bundle,
        )

    def act(self, observation: Any, **opts: Any) -> ActResult:
        """One observation; the same options as :meth:`act_batch`."""
        answer = self.served.act(observation, **opts)
        return ActResult(
            action=answer.actions[0, ...],
            strategy=answer.strategy,
            members=answer.members,
            agreement=float(answer.agreement[0]),
            member_actions=None if answer.member_actions is None else answer.member_actions[:, 0],
            bundle=answer.bundle,
        )
