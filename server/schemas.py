"""Pydantic models of the HTTP API: request validation and the OpenAPI docs."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Annotated, Any

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    StrictBool,
    StrictInt,
    create_model,
)

from seerl.act_contract import ACT_OPTIONS, MAX_SEED, ActOption


def error_message(
    errors: Iterable[Mapping[str, Any]], accepted: Iterable[str] | None = None
) -> str:
    """Pydantic's errors (``exc.errors()``) as one readable line: 'field: what was expected; ...'.

    The one formatter of validation errors for every route; ``accepted`` names the fields a body
    may have, for the message of an unknown one.
    """
    known = sorted(accepted) if accepted is not None else None
    parts = []
    for err in errors:
        loc = ".".join(str(p) for p in err.get("loc", ())) or "body"
        if err.get("type") == "extra_forbidden" and known is not None:
            parts.append(f"unknown field {loc!r}; accepted fields: {known}")
        else:
            parts.append(f"{loc}: {err.get('msg', 'invalid')}")
    return "; ".join(parts) or "invalid request"


def _whole_number(value: Any) -> Any:
    # JSON has one number type: 5.0 is the integer 5 (JSON Schema's "integer" says so too), so a
    # client's serializer may write either; true/false and strings stay refused (StrictInt).
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


WholeInt = Annotated[StrictInt, BeforeValidator(_whole_number)]
_ARRAY_DOC = (
    "nested lists (JSON) or, in msgpack, a map {__ndarray__: true, dtype, shape, data: bin}"
)
# How each kind of act option is validated (``seerl.act_contract``): its type and constraints.
_KIND_FIELDS: dict[str, tuple[Any, dict[str, Any]]] = {
    "strategy": (str | None, {}),
    "params": (dict[str, Any] | None, {}),
    "members": (list[WholeInt] | None, {}),
    "flag": (StrictBool, {}),
    "seed": (WholeInt | None, {"ge": 0, "le": MAX_SEED}),
}


def act_request_model(options: Sequence[ActOption] = ACT_OPTIONS) -> type[BaseModel]:
    """The pydantic model of an /act body: exactly one of observation/observations, and the
    contract's options (``seerl.act_contract``) with their defaults and descriptions."""
    fields: dict[str, Any] = {
        "observation": (
            Any,
            Field(default=None, description=f"one observation of the observation space: "
                  f"{_ARRAY_DOC}"),
        ),
        "observations": (
            Any, Field(default=None, description=f"a batch, leading axis N >= 1: {_ARRAY_DOC}")
        ),
    }  # fmt: skip
    for option in options:
        annotation, constraints = _KIND_FIELDS[option.kind]
        fields[option.name] = (
            annotation,
            Field(default=option.default, description=option.description, **constraints),
        )
    return create_model(
        "ActRequest",
        __config__=ConfigDict(extra="forbid", arbitrary_types_allowed=True),
        __doc__="Body of POST /act and of each WS /act/ws message: exactly one of "
        "observation/observations.",
        **fields,
    )


ActRequest = act_request_model()


class ActResponse(BaseModel):
    """Answer of /act: `action` for one observation, `actions` for a batch."""

    action: Any = Field(default=None, description="the ensemble action (single observation)")
    actions: Any = Field(default=None, description="the ensemble actions, one per observation")
    strategy: str
    members: list[int] = Field(description="snapshot indices of the members used, in order")
    agreement: float | list[float] = Field(
        description="discrete: share of members choosing the returned action; continuous: 1 - "
        "mean member distance to it over the action box diagonal; per observation"
    )
    member_actions: Any = Field(
        default=None,
        description="when return_members: shape (m, ...) for one observation, (m, N, ...) for a "
        "batch, members in the order of `members`",
    )
    bundle: str = Field(description="id of the bundle that produced this answer")
    candidate: str | None = Field(
        default=None,
        description="under 'auto' (and the default answer of --default auto): the decision "
        "table's candidate that served this episode",
    )
    episode: str | None = Field(
        default=None, description="under 'auto': the episode this answer belongs to"
    )


class ErrorResponse(BaseModel):
    """Every 4xx/5xx answer: a message that says what was expected."""

    detail: str
    status: int


class StrategyInfo(BaseModel):
    name: str
    description: str
    params: dict[str, Any]


class MemberInfo(BaseModel):
    index: int
    cycle: int | None = None
    step: int | None = None
    weight: float
    train_return: float | None = None
    selected: bool
    algorithm: str | None = Field(
        default=None,
        description="the member's own learner (bundle format 2); else the bundle's algorithm name",
    )
    policy: dict[str, Any] = Field(
        description="the member's policy architecture spec (its own in a mixed bundle)"
    )
    source: dict[str, Any] | None = Field(
        default=None,
        description="where an imported member came from (seerl import): its file, sha256, "
        "algorithm; null for a member trained by seerl train",
    )
    kind: str = Field(
        default="snapshot",
        description="'snapshot' (one cycle's policy) or 'weight-average' (the uniform average "
        "of the weights of the snapshots in `averages`)",
    )
    averages: list[int] | None = Field(
        default=None, description="the snapshots a weight-average member averages"
    )
    measured_return: float | None = Field(
        default=None,
        description="mean return of the member's greedy episodes when it was written",
    )


class InfoResponse(BaseModel):
    """GET /info: the manifest summary of the loaded bundle."""

    bundle: str
    format_version: int
    env: dict[str, Any]
    observation_space: dict[str, Any]
    action_space: dict[str, Any]
    algorithm: dict[str, Any] = Field(
        description="the training algorithm and its settings; `name` is the learner, or "
        "'mixed' for a bundle of several learners (B2), whose `algos` gives the mix, e.g. "
        "'a2c:2,acer:2,acktr:1'; each member's own learner is in members[].algorithm"
    )
    policy: dict[str, Any] | None = Field(
        description="the policy spec every member shares; null when the members' specs differ "
        "(a mixed bundle: see members[].policy)"
    )
    members: list[MemberInfo]
    bundle_members: int = Field(
        description="members the bundle holds, loaded or not (members lists the loaded ones: "
        "seerl serve --members)"
    )
    strategies: list[StrategyInfo]
    default_strategy: str = Field(
        description="the strategy of a request that names none (the decision's, when the "
        "bundle has one)"
    )
    default_members: list[int] | None = Field(
        default=None,
        description="the members a request naming neither strategy nor members is answered "
        "with (the decision's winner: a strategy over members, or one member alone); null: the "
        "ensemble members",
    )
    ensemble_members: list[int] = Field(
        default_factory=list,
        description="the members a request that names a strategy but no members aggregates",
    )
    decision: dict[str, Any] | None = Field(
        default=None,
        description="how the default answer was decided: every candidate's mean, std and 95 % "
        "interval over paired episodes, the winner, and its confirmation on fresh episodes "
        "beside the last snapshot; null for a bundle without a decision",
    )
    default_answer: str = Field(
        default="decision",
        description="'decision': a request naming neither strategy nor members gets the "
        "decision's winner; 'auto': with an `episode` id it gets the candidate the bandit "
        "assigned that episode",
    )
    auto: dict[str, Any] | None = Field(
        default=None,
        description="strategy 'auto' (null where it is off): per candidate its served episodes, "
        "mean, 95 % interval (prior + served), share of auto traffic, the leader, the baseline "
        "(the decision's winner), alpha and the conservative margin",
    )
    limits: dict[str, int]


class ReloadRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    bundle: str = Field(min_length=1, description="path of a bundle directory on the server")


class ReloadResponse(BaseModel):
    bundle: str
    previous: str
    members: list[int]


class HealthResponse(BaseModel):
    status: str
    bundle: str | None = None
