"""The served ensemble as one ONNX graph (docs/export.md), and the fused forward alone.

:func:`export_onnx` turns a :class:`~seerl.served.ServedEnsemble` and a decision (a strategy, its
parameters, the members) into one graph: normalisation -> fused forward of those members -> the
strategy -> clipping -> agreement, with a dynamic batch axis, greedy (each member's mode), and
the bundle id, strategy, params, members and spaces in its metadata. Its answers are those of
``POST /act`` with ``deterministic: true`` and no ``seed`` (``tests/graph/test_parity.py``), vote
ties included: both give a tie to the smallest tied action (``seerl.graph.strategies.TIE_RULE``).

The export runs ``torch.onnx.export`` (the torch.export-based exporter; it needs the packages of
the ``onnx`` extra: onnx, onnxscript) on the modules of ``seerl.graph.modules``.
"""

from __future__ import annotations

import json
import logging
import os
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from seerl import __version__
from seerl.atomic import write_bytes_atomic
from seerl.ensemble import StackedEnsemble
from seerl.graph.modules import ENSEMBLE_OUTPUTS, OBSERVATION, EnsembleGraph, MemberGraph
from seerl.graph.strategies import TIE_RULE, NotExportable, graph_kernel
from seerl.served import ServedEnsemble, compact_space
from seerl.spaces import BoxSpace, DiscreteSpace, Space

GRAPH_FORMAT = 1  # the version of the graph's contract (inputs, outputs, metadata keys)
ONNX_EXTRA = "ONNX export needs the 'onnx' extra: pip install 'seerl[onnx]' (onnx, onnxscript)"
META_PREFIX = "seerl."


@dataclass(frozen=True)
class Decision:
    """What one graph computes: ``strategy`` with ``params`` over ``members`` (snapshot indices)."""

    strategy: str
    members: tuple[int, ...]
    params: dict[str, Any]


def resolve_decision(
    served: ServedEnsemble,
    strategy: str | None = None,
    members: Sequence[int] | None = None,
    params: Mapping[str, Any] | None = None,
) -> tuple[Decision, np.ndarray]:
    """The decision to export and the rows of the served stack it combines.

    The members follow ``POST /act``'s one rule (``ServedEnsemble.resolve``): naming neither
    strategy nor members is the bundle's default answer (its decision); a strategy named without
    members combines the ensemble members (the selected ones); members named without a strategy
    take the default strategy. ``ValueError`` for a strategy of the other action kind, unknown
    members or params; :class:`NotExportable` for a strategy that is not a tensor program.
    """
    request = served.resolve(
        strategy, None if members is None else list(members), dict(params) if params else None
    )
    graph_kernel(request.name)  # refuses a strategy without a tensor kernel, saying why
    return Decision(request.name, tuple(request.members), request.params), request.rows


def example_observations(space: Space, n: int = 2) -> torch.Tensor:
    """n valid observations of ``space`` (the export traces the graph on them)."""
    if isinstance(space, DiscreteSpace):
        return torch.zeros(n, dtype=torch.int64)
    assert isinstance(space, BoxSpace)
    low = np.where(np.isfinite(space.low), space.low, -1.0)
    high = np.where(np.isfinite(space.high), space.high, 1.0)
    value = np.broadcast_to((low + high) / 2, (n, *space.shape))
    integer = np.issubdtype(np.dtype(space.dtype), np.integer)
    return torch.from_numpy(
        np.ascontiguousarray(value.astype(space.dtype if integer else np.float32))
    )


def _to_onnx(module: torch.nn.Module, example: torch.Tensor, outputs: Sequence[str]) -> Any:
    """``torch.onnx.export`` of ``module`` with a dynamic batch axis -> the ``onnx.ModelProto``."""
    try:
        import onnx  # noqa: F401
        import onnxscript  # noqa: F401
    except ImportError:
        raise NotExportable(ONNX_EXTRA) from None
    # torch's exporter logs one line per optional torchvision op it skips; none apply here
    registration = logging.getLogger("torch.onnx._internal.exporter._registration")
    level = registration.level
    registration.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")
            program = torch.onnx.export(
                module.eval(),
                (example,),
                dynamo=True,
                input_names=[OBSERVATION],
                output_names=list(outputs),
                dynamic_shapes=({0: torch.export.Dim("batch", min=1)},),
                verbose=False,
            )
    finally:
        registration.setLevel(level)
    assert program is not None
    return program.model_proto


def _set_metadata(model: Any, metadata: Mapping[str, Any]) -> None:
    for key, value in metadata.items():
        entry = model.metadata_props.add()
        entry.key = META_PREFIX + key
        entry.value = value if isinstance(value, str) else json.dumps(value)


def graph_metadata(served: ServedEnsemble, decision: Decision, rows: np.ndarray) -> dict[str, Any]:
    """The metadata an exported graph carries (docs/export.md), values as JSON."""
    manifest = served.bundle.manifest
    return {
        "graph_format": GRAPH_FORMAT,
        "bundle": served.id,
        "strategy": decision.strategy,
        "params": decision.params,
        "members": list(decision.members),
        "weights": [float(w) for w in served.weights[rows]],
        "kind": served.kind,
        "deterministic": True,
        "tie_break": TIE_RULE if served.kind == "discrete" else None,
        "observation_space": compact_space(manifest["observation_space"]),
        "action_space": compact_space(manifest["action_space"]),
        "env": manifest.get("env", {}),
        "outputs": list(ENSEMBLE_OUTPUTS),
        "seerl_version": __version__,
    }


def ensemble_graph(served: ServedEnsemble, decision: Decision, rows: np.ndarray) -> EnsembleGraph:
    """The torch module of ``decision``: a stack of just its members, the strategy, the bounds."""
    ensemble = served.ensemble
    if list(rows) != list(range(ensemble.m)):
        ensemble = ensemble.subset([int(r) for r in rows])
    return EnsembleGraph(
        ensemble,
        kind=served.kind,
        strategy=decision.strategy,
        weights=served.weights[rows],
        params=decision.params,
        low=served.low,
        high=served.high,
    )


def export_onnx(
    served: ServedEnsemble,
    path: str | os.PathLike | None = None,
    *,
    strategy: str | None = None,
    members: Sequence[int] | None = None,
    params: Mapping[str, Any] | None = None,
) -> bytes:
    """The ensemble's answer as one ONNX graph (bytes), also written atomically to ``path``.

    ``strategy``/``members``/``params`` as in ``POST /act``; unset ones take the bundle's default
    answer (:func:`resolve_decision`). Raises ``ValueError`` (or its :class:`NotExportable`)
    saying what does not fit.
    """
    decision, rows = resolve_decision(served, strategy, members, params)
    module = ensemble_graph(served, decision, rows)
    model = _to_onnx(module, example_observations(served.observation_space), ENSEMBLE_OUTPUTS)
    model.doc_string = (
        f"SEERL bundle {served.id}: {decision.strategy} over members {list(decision.members)}"
    )
    _set_metadata(model, graph_metadata(served, decision, rows))
    data = model.SerializeToString()
    if path is not None:
        write_bytes_atomic(Path(path), data)
    return data


def export_member_graph(ensemble: StackedEnsemble) -> tuple[bytes, tuple[str, ...]]:
    """The fused forward of every member as ONNX: (bytes, the names of its outputs, fields of
    ``PolicyOutput``), for ``seerl serve --backend onnx``."""
    example = example_observations(ensemble.obs_space)
    module = MemberGraph(ensemble, example)
    return _to_onnx(module, example, module.fields).SerializeToString(), module.fields
