"""Acting next to the controller: the server's ensemble as ONNX graphs run in this process.

:class:`LocalGraphs` is the local mode of :class:`clients.client.SeerlClient` (``local=True``)
and so of ``RemotePolicy(url, local=True)``: each decision asked for (strategy, members, params)
is fetched once from ``GET /model.onnx`` and then answered in process by ONNX Runtime, with no
request on the way. A background thread asks ``GET /info`` every ``refresh_s`` seconds; when it
names another bundle (``POST /admin/reload`` on the server), every graph held is fetched again
and swapped in at once, while acting goes on with the old ones. If the server cannot be reached,
the graphs held keep answering.
"""

from __future__ import annotations

import json
import logging
import threading
from typing import TYPE_CHECKING, Any, Protocol

from clients.wire import SeerlError
from seerl.act_contract import ActOptions, act_options
from seerl.graph.onnx_policy import OnnxPolicy
from seerl.served import ActBatchResult, ActResult

if TYPE_CHECKING:
    from collections.abc import Sequence
    from typing import Unpack

log = logging.getLogger("seerl.clients")


class GraphSource(Protocol):
    """What the graphs are fetched through: a ``clients.client.GraphSource``."""

    def info(self) -> dict: ...

    def model_onnx(
        self,
        strategy: str | None = None,
        members: Sequence[int] | None = None,
        params: dict[str, Any] | None = None,
    ) -> tuple[bytes, str]: ...

    def twin(self) -> GraphSource: ...

    def __enter__(self) -> GraphSource: ...

    def __exit__(self, *exc: object) -> None: ...


# (strategy, members, params as JSON) as asked for; None: the server's default decision
DecisionKey = tuple[str | None, tuple[int, ...] | None, str]


def _key(
    strategy: str | None, members: Sequence[int] | None, params: dict[str, Any] | None
) -> DecisionKey:
    chosen = None if members is None else tuple(int(k) for k in members)
    return strategy, chosen, json.dumps(params or {}, sort_keys=True)


class LocalGraphs:
    """The graphs of one server's ensemble, fetched on first use, refetched on a new bundle."""

    def __init__(self, client: GraphSource, *, refresh_s: float = 1.0, threads: int = 1) -> None:
        if refresh_s < 0:
            raise ValueError(f"refresh_s must be >= 0 (0: no background refresh), got {refresh_s}")
        self.client = client
        self.threads = threads
        self.refresh_s = refresh_s
        self._graphs: dict[DecisionKey, OnnxPolicy] = {}
        self._lock = threading.Lock()  # guards fetching and swapping, never acting
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.bundle: str | None = None  # the bundle every held graph was made from
        self.refreshes = 0  # times the graphs were fetched again for a new bundle

    # ------------------------------------------------------------------ fetching

    def _fetch(self, client: GraphSource, key: DecisionKey) -> OnnxPolicy:
        strategy, members, params = key
        data, _ = client.model_onnx(strategy, members, json.loads(params) or None)
        return OnnxPolicy(data, self.threads)

    def policy(
        self,
        strategy: str | None = None,
        members: Sequence[int] | None = None,
        params: dict[str, Any] | None = None,
    ) -> OnnxPolicy:
        """The graph of this decision, fetched now if it is not held yet."""
        key = _key(strategy, members, params)
        policy = self._graphs.get(key)
        if policy is not None:
            return policy
        with self._lock:
            policy = self._graphs.get(key)
            if policy is None:
                policy = self._fetch(self.client, key)
                held = self._graphs
                if self.bundle is not None and policy.bundle != self.bundle:
                    held = {}  # another bundle is served now: the others are fetched on use
                self._graphs = {**held, key: policy}
                self.bundle = policy.bundle
                self._start()
            return policy

    def _refetch(self, client: GraphSource, bundle: str) -> bool:
        """Fetch every held graph again; swap them in only if all come from ``bundle``."""
        fresh = {key: self._fetch(client, key) for key in self._graphs}
        if any(p.bundle != bundle for p in fresh.values()):
            return False  # the server moved on again while fetching: try on the next check
        self._graphs, self.bundle = fresh, bundle
        self.refreshes += 1
        return True

    def refresh(self, client: GraphSource | None = None) -> bool:
        """Ask ``GET /info`` for the bundle id; on a new one, fetch every held graph again.
        True when the graphs were replaced."""
        client = client or self.client
        bundle = client.info()["bundle"]
        if bundle == self.bundle or not self._graphs:
            return False
        with self._lock:
            if bundle == self.bundle:
                return False
            log.info("bundle %s replaced %s: fetching its graphs", bundle, self.bundle)
            return self._refetch(client, bundle)

    def _start(self) -> None:
        if self.refresh_s > 0 and self._thread is None:
            self._thread = threading.Thread(
                target=self._watch, name="seerl-graph-refresh", daemon=True
            )
            self._thread.start()

    def _watch(self) -> None:

        with self.client.twin() as client:  # its own connections: httpx clients stay per thread
            while not self._stop.wait(self.refresh_s):
                try:
                    self.refresh(client)
                except (SeerlError, ValueError, KeyError) as exc:
                    log.warning("graph refresh failed, acting on with the graphs held: %s", exc)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None

    # ------------------------------------------------------------------ acting

    def _graph_for(self, options: ActOptions) -> OnnxPolicy:
        if not options["deterministic"]:
            raise ValueError(
                "local acting runs the exported greedy graph; deterministic=False (sampled member "
                "actions) needs the server: use a client without local=True"
            )
        return self.policy(options["strategy"], options["members"], options["params"])

    def act_batch(self, observations: Any, **opts: Unpack[ActOptions]) -> ActBatchResult:
        """The ensemble's actions for a batch, computed here; options as ``POST /act``
        (``seed`` changes nothing: the graph breaks vote ties by its rule)."""
        options = act_options(opts)
        graph = self._graph_for(options)
        return graph.act_batch(observations, return_members=options["return_members"])

    def act(self, observation: Any, **opts: Unpack[ActOptions]) -> ActResult:
        """One observation; the options of :meth:`act_batch`."""
        options = act_options(opts)
        graph = self._graph_for(options)
        return graph.act(observation, return_members=options["return_members"])
