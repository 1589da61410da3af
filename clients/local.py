"""The server's /act computed in-process from a bundle: same fused forward, same strategies.

:class:`LocalEnsemble` has the client's ``info()`` / ``act()`` / ``act_batch()`` interface, so the
evaluation runner drives a bundle directory and a server the same way (``seerl evaluate
--bundle``), and on the same seeds both give the same actions. It is a thin wrapper of the core's
:class:`seerl.served.ServedEnsemble` (the object the server serves), whose answers are the
client's result types: clients never import the server.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

from seerl.act_contract import ActOptions
from seerl.served import ActBatchResult, ActResult, ServedEnsemble

if TYPE_CHECKING:
    from typing import Unpack


class LocalEnsemble:
    """A loaded bundle answering like ``POST /act``; ``members`` as ``seerl serve --members``."""

    def __init__(self, bundle_dir: str | os.PathLike, members: str | Iterable[int] = "selected"):
        self.served = ServedEnsemble.load(bundle_dir, members=members)
        self.bundle = self.served.bundle
        self.ensemble = self.served.ensemble  # the stacked forward of the loaded members
        self.kind = self.served.kind  # "discrete" | "continuous"
        self.strategies = list(self.served.strategies)  # those valid for the action space
        self.default_strategy = self.served.default_strategy

    def info(self) -> dict[str, Any]:
        """What ``GET /info`` answers for this bundle, plus ``all_members`` (every manifest
        member, loaded or not: the evaluation's last-snapshot reference needs them)."""
        return self.served.info()

    def act_batch(self, observations: Any, **opts: Unpack[ActOptions]) -> ActBatchResult:
        """The ensemble's actions for a batch (N, *obs_shape); options as ``POST /act``."""
        return self.served.act_batch(observations, **opts)

    def act(self, observation: Any, **opts: Unpack[ActOptions]) -> ActResult:
        """One observation; the same options as :meth:`act_batch`."""
        return self.served.act(observation, **opts)
