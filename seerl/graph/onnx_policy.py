"""Acting with an exported graph in ONNX Runtime: in a client's process, or as a server's forward.

:class:`OnnxPolicy` runs a graph of ``seerl export`` (or ``GET /model.onnx``) and answers like
``ServedEnsemble.act_batch`` for the one decision the graph holds (its strategy, params and
members, read from its metadata). :func:`with_onnx_forward` gives a served ensemble whose fused
forward runs in ONNX Runtime, the strategies staying per request (``seerl serve --backend onnx``).

ONNX Runtime comes with the ``onnx`` extra; it is imported when a graph is first run.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from seerl.act_contract import ActOptions, act_options
from seerl.combine import MemberOutputs
from seerl.ensemble import StackedEnsemble
from seerl.graph.export import GRAPH_FORMAT, META_PREFIX, export_member_graph
from seerl.graph.modules import OBSERVATION
from seerl.served import MAX_STACKS, ActBatchResult, ActResult, Rows, ServedEnsemble
from seerl.spaces import check_observations, space_from_json
from seerl.strategies import STRATEGIES

if TYPE_CHECKING:
    from typing import Unpack

RUNTIME_EXTRA = "acting with ONNX graphs needs the 'onnx' extra: pip install 'seerl[onnx]'"


def inference_session(model: bytes | str | os.PathLike, threads: int = 1) -> Any:
    """An ONNX Runtime session on the CPU with ``threads`` intra-op threads (1 is fastest for
    small MLPs at batch 1, as for torch)."""
    try:
        import onnxruntime
    except ImportError:
        raise RuntimeError(RUNTIME_EXTRA) from None
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.log_severity_level = 3  # errors only
    source = model if isinstance(model, bytes) else str(model)
    try:
        return onnxruntime.InferenceSession(source, options, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own error types for a bad file
        raise ValueError(f"not an ONNX graph ONNX Runtime can load: {exc}") from exc


def graph_metadata(session: Any) -> dict[str, Any]:
    """The ``seerl.*`` metadata of a loaded graph (JSON values decoded), prefix dropped."""
    raw = session.get_modelmeta().custom_metadata_map
    out: dict[str, Any] = {}
    for key, value in raw.items():
        if key.startswith(META_PREFIX):
            try:
                out[key[len(META_PREFIX) :]] = json.loads(value)
            except json.JSONDecodeError:
                out[key[len(META_PREFIX) :]] = value
    return out


class OnnxPolicy:
    """An exported ensemble graph answering like ``ServedEnsemble.act_batch``, in process.

    The graph holds one decision: a request may leave ``strategy``, ``members`` and ``params``
    unset or name the graph's own; anything else, or ``deterministic=False`` (the graph is
    greedy), is a ``ValueError`` saying what the graph computes. ``seed`` changes nothing: the
    graph breaks vote ties by its rule (``metadata["tie_break"]``).
    """

    def __init__(self, model: bytes | str | os.PathLike, threads: int = 1) -> None:
        self.session = inference_session(model, threads)
        meta = graph_metadata(self.session)
        if meta.get("graph_format") != GRAPH_FORMAT:
            raise ValueError(
                f"not a SEERL ensemble graph of format {GRAPH_FORMAT} (its seerl.graph_format "
                f"metadata is {meta.get('graph_format')!r}); export it with `seerl export`"
            )
        self.metadata = meta
        self.bundle: str = meta["bundle"]
        self.strategy: str = meta["strategy"]
        self.members: list[int] = [int(k) for k in meta["members"]]
        self.params: dict[str, Any] = dict(meta["params"])
        self.kind: str = meta["kind"]
        self.observation_space = space_from_json(meta["observation_space"])
        self.action_space = space_from_json(meta["action_space"])

    @classmethod
    def load(cls, path: str | os.PathLike, threads: int = 1) -> OnnxPolicy:
        return cls(Path(path).read_bytes(), threads)

    def info(self) -> dict[str, Any]:
        """What ``GET /info`` says of the answer this graph gives (its one strategy)."""
        strategy = STRATEGIES[self.strategy]
        return {
            "bundle": self.bundle,
            "env": self.metadata.get("env", {}),
            "observation_space": self.metadata["observation_space"],
            "action_space": self.metadata["action_space"],
            "members": [
                {"index": k, "weight": w}
                for k, w in zip(self.members, self.metadata["weights"], strict=True)
            ],
            "strategies": [
                {"name": strategy.name, "description": strategy.description, "params": self.params}
            ],
            "default_strategy": self.strategy,
        }

    def _check(self, options: ActOptions) -> None:
        computes = (
            f"this graph computes {self.strategy!r} with params {self.params} over members "
            f"{self.members}, greedily"
        )
        name = options["strategy"]
        if name is not None and name != self.strategy:
            raise ValueError(f"strategy {name!r} asked, but {computes}; export another graph")
        members = options["members"]
        if members is not None and [int(k) for k in members] != self.members:
            raise ValueError(f"members {list(members)} asked, but {computes}")
        if options["params"]:
            wanted = STRATEGIES[self.strategy].resolve_params(options["params"])
            if wanted != self.params:
                raise ValueError(f"params {options['params']} asked, but {computes}")
        if not options["deterministic"]:
            raise ValueError(
                f"deterministic=False asks for sampled member actions, but {computes}; "
                "sampling needs the server (POST /act)"
            )

    def act_batch(self, observations: Any, **opts: Unpack[ActOptions]) -> ActBatchResult:
        """The graph's actions for a batch (N, *obs_shape); options as ``POST /act``."""
        options = act_options(opts)
        self._check(options)
        obs = check_observations(observations, self.observation_space, batched=True)
        action, agreement, member_actions = self.session.run(
            None, {OBSERVATION: np.ascontiguousarray(obs)}
        )
        return ActBatchResult(
            actions=action,
            strategy=self.strategy,
            members=list(self.members),
            agreement=agreement,
            member_actions=member_actions if options["return_members"] else None,
            bundle=self.bundle,
        )

    def act(self, observation: Any, **opts: Unpack[ActOptions]) -> ActResult:
        """One observation (no batch axis); the options of :meth:`act_batch`."""
        check_observations(observation, self.observation_space, batched=False)
        return self.act_batch(np.asarray(observation)[None], **opts).single()


class OnnxForward:
    """The fused forward of a stacked ensemble in ONNX Runtime: obs (N, ...) -> MemberOutputs."""

    def __init__(self, ensemble: StackedEnsemble, threads: int = 1) -> None:
        data, self.fields = export_member_graph(ensemble)
        self.session = inference_session(data, threads)

    def __call__(self, obs: np.ndarray) -> MemberOutputs:
        outputs = self.session.run(None, {OBSERVATION: np.ascontiguousarray(obs)})
        named = dict(zip(self.fields, outputs, strict=True))
        return MemberOutputs(
            named["action"], named.get("logits"), named.get("mean"), named.get("log_std")
        )


@dataclass(frozen=True, eq=False)
class OnnxServedEnsemble(ServedEnsemble):
    """A served ensemble whose fused forward runs in ONNX Runtime; everything else unchanged."""

    onnx_forward: OnnxForward | None = None
    onnx_threads: int = 1
    # member set (rows) -> its stack's forward in ONNX Runtime, exported on first use
    _onnx_forwards: dict[tuple[int, ...], OnnxForward] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    def forward(self, obs: np.ndarray, rows: Rows | None = None) -> MemberOutputs:
        assert self.onnx_forward is not None  # with_onnx_forward sets it
        key = self.stack_key(rows)
        if key is None:
            return self.onnx_forward(obs)
        return self.member_set_forward(key)(obs)

    def member_set_forward(self, key: tuple[int, ...]) -> OnnxForward:
        """The ONNX forward of the stack of rows ``key`` (``ServedEnsemble.stack``), exported once."""
        forward = self._onnx_forwards.get(key)
        if forward is None:
            if len(self._onnx_forwards) >= MAX_STACKS:
                self._onnx_forwards.clear()
            forward = OnnxForward(self.stack(key), self.onnx_threads)
            self._onnx_forwards[key] = forward
        return forward


def with_onnx_forward(served: ServedEnsemble, threads: int = 1) -> OnnxServedEnsemble:
    """``served`` answering with its stacked forward exported to ONNX and run in ONNX Runtime.
    The default answer's member set is exported now, with the whole stack: the request most
    clients send never waits for an export."""
    same = {f.name: getattr(served, f.name) for f in fields(served) if f.init}
    onnx = OnnxServedEnsemble(
        **same, onnx_forward=OnnxForward(served.ensemble, threads), onnx_threads=threads
    )
    if served.default_members is not None:
        key = onnx.stack_key(served.resolve(None, None).rows)
        if key is not None:
            onnx.member_set_forward(key)
    return onnx
