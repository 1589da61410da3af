"""GET /info: the manifest summary of the bundle being served (DESIGN §7)."""

from __future__ import annotations

from fastapi import APIRouter

from seerl.bundle import FORMAT_VERSION, member_algorithm
from seerl.policies import PolicySpec
from seerl.strategies import STRATEGIES
from server.schemas import ErrorResponse, InfoResponse, MemberInfo, StrategyInfo
from server.state import ApiKey, State, current_bundle

router = APIRouter(tags=["info"])


def _compact_space(space: dict) -> dict:
    """A space's JSON; more than 64 equal bounds (an image's 28k) become one number.

    ``seerl.spaces.space_from_json`` broadcasts a single bound to the shape, so it reads both forms.
    """
    out = dict(space)
    for key in ("low", "high"):
        values = out.get(key)
        if isinstance(values, list) and len(values) > 64 and all(v == values[0] for v in values):
            out[key] = values[0]
    return out


def _shared_policy(specs: list[PolicySpec]) -> dict | None:
    """The spec the loaded members share, or None when they differ (a mixed bundle)."""
    return specs[0].to_json() if all(s == specs[0] for s in specs) else None


@router.get(
    "/info",
    response_model=InfoResponse,
    responses={503: {"model": ErrorResponse, "description": "no bundle loaded yet"}},
)
async def info(state: State, _: ApiKey) -> InfoResponse:
    """Bundle id, env, spaces, algorithm, loaded members and the strategies valid here."""
    loaded = current_bundle(state)
    manifest = loaded.bundle.manifest
    env = manifest.get("env", {})
    return InfoResponse(
        bundle=loaded.id,
        format_version=int(manifest.get("format_version", FORMAT_VERSION)),
        env={
            "id": env.get("id"),
            "kwargs": env.get("kwargs", {}),
            "wrappers": env.get("wrappers", []),
        },
        observation_space=_compact_space(manifest["observation_space"]),
        action_space=_compact_space(manifest["action_space"]),
        algorithm=manifest.get("algorithm", {}),
        policy=_shared_policy(loaded.bundle.specs),
        members=[
            MemberInfo(
                index=int(r["index"]),
                cycle=r.get("cycle"),
                step=r.get("step"),
                weight=float(r.get("weight", 0.0)),
                train_return=r.get("train_return"),
                selected=bool(r.get("selected", False)),
                algorithm=member_algorithm(manifest, r),
                policy=spec.to_json(),
                source=r.get("source") if isinstance(r.get("source"), dict) else None,
            )
            for r, spec in zip(loaded.bundle.members, loaded.bundle.specs, strict=True)
        ],
        strategies=[
            StrategyInfo(
                name=name,
                description=STRATEGIES[name].description,
                params=dict(STRATEGIES[name].params),
            )
            for name in loaded.strategies
        ],
        default_strategy=loaded.default_strategy,
        limits={
            "max_batch": state.settings.max_batch,
            "max_body_bytes": state.settings.max_body_bytes,
            "max_concurrency": state.settings.max_concurrency,
        },
    )
