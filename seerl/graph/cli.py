"""``seerl export``: a bundle's answer as one ONNX graph (docs/export.md)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from seerl.cli import CommandError, HelpFormatter

CHECK_OBSERVATIONS = 256  # random in-bounds observations the written graph is checked on


def build_parser(command: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=f"seerl {command}",
        description="Write the bundle's ensemble as one ONNX graph: observation normalisation, "
        "the fused forward of the members, the strategy, clipping to the action space; dynamic "
        "batch axis, greedy. It answers as POST /act with deterministic: true, checked on "
        f"{CHECK_OBSERVATIONS} random observations before the command returns (docs/export.md).",
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "bundle",
        metavar="BUNDLE",
        help="bundle directory (or a run directory holding one, or the name of an embedded bundle)",
    )
    p.add_argument(
        "--onnx", metavar="OUT.onnx", type=Path, required=True, help="the ONNX file to write"
    )
    p.add_argument(
        "--strategy", default=None, help="strategy of the graph (default: the bundle's default)"
    )
    p.add_argument(
        "--members",
        type=int,
        nargs="+",
        default=None,
        metavar="K",
        help="snapshot indices to combine (default: the bundle's default members)",
    )
    p.add_argument(
        "--params",
        default=None,
        metavar="JSON",
        help="strategy parameters as a JSON object, e.g. '{\"bins\": 7}' (default: its defaults)",
    )
    p.add_argument(
        "--no-check", action="store_true", help="skip checking the graph against the ensemble"
    )
    return p


def _params(text: str | None) -> dict | None:
    if text is None:
        return None
    try:
        params = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CommandError(
            f"--params must be a JSON object, e.g. '{{\"bins\": 7}}': {exc}"
        ) from None
    if not isinstance(params, dict):
        raise CommandError(f"--params must be a JSON object, got {type(params).__name__}")
    return params


def vote_ties(member_actions: np.ndarray) -> np.ndarray:
    """(N,) whether the members' vote (m, N) ties between two or more actions."""
    counts = np.stack([(member_actions == a).sum(axis=0) for a in member_actions])  # (m, N)
    top = counts.max(axis=0)
    return (counts == top).sum(axis=0) > top  # more members at the top count than one action has


def check_graph(served, data: bytes, n: int = CHECK_OBSERVATIONS, seed: int = 0) -> float:
    """Largest |graph - served ensemble| over n random observations (0 for discrete actions,
    whose answers must be equal, vote ties included: without a seed both give a tie to the
    smallest tied action); ValueError when they disagree."""
    from seerl.graph.onnx_policy import OnnxPolicy
    from seerl.spaces import sample_observations

    policy = OnnxPolicy(data)
    obs = sample_observations(served.observation_space, n, np.random.default_rng(seed))
    graph = policy.act_batch(obs)
    served_answer = served.act_batch(
        obs, strategy=policy.strategy, members=policy.members, params=policy.params
    )
    if served.kind == "discrete":
        differ = graph.actions != served_answer.actions
        if differ.any():
            raise ValueError(f"the graph disagrees with the ensemble on {int(differ.sum())} of {n}")
        return 0.0
    diff = float(np.max(np.abs(graph.actions.astype(np.float64) - served_answer.actions)))
    if diff > 1e-4:
        raise ValueError(f"the graph's actions differ from the ensemble's by up to {diff:.3g}")
    return diff


def _summary(served, data: bytes) -> str:
    import onnx

    meta = {p.key: p.value for p in onnx.load_from_string(data).metadata_props}
    return (
        f"bundle {served.id}, {meta['seerl.strategy']} over members {meta['seerl.members']}, "
        f"params {meta['seerl.params']}"
    )


def run(command: str, args: argparse.Namespace) -> int:
    from seerl.atomic import write_bytes_atomic
    from seerl.embedded import bundle_argument
    from seerl.graph.export import export_onnx
    from seerl.served import ServedEnsemble

    params = _params(args.params)
    path = bundle_argument(args.bundle, command)
    load = "selected" if args.members is None else args.members
    served = ServedEnsemble.load(path, members=load)
    options = {"strategy": args.strategy, "members": args.members, "params": params}
    data = export_onnx(served, **options)
    note = ""
    if not args.no_check:
        try:
            diff = check_graph(served, data)
        except RuntimeError as exc:  # ONNX Runtime missing: the graph is written unchecked
            note = f"; not checked ({exc})"
        else:
            note = f"; checked on {CHECK_OBSERVATIONS} observations, max |diff| {diff:.1e}"
    write_bytes_atomic(args.onnx, data)
    print(f"wrote {args.onnx} ({len(data):,} bytes): {_summary(served, data)}{note}")
    return 0
