"""The options of an act request, declared once: :class:`ActOptions`.

Each key of the TypedDict is an option of ``POST /act`` (besides the observations) and of every act
method (``ServedEnsemble``, ``LocalEnsemble``, ``SeerlClient``, the WebSocket sessions, the ONNX
graphs). Its annotation carries an :class:`Option`: the default, the *kind* and the description.
Everything else is derived from this one declaration (:data:`ACT_OPTIONS`):

- :func:`act_options`: the keyword check and the defaults of every act method;
- ``server.schemas.ActRequest``: the server's validation (a pydantic model built from the table);
- ``server.openapi.act_schemas``: the ``/act`` body of the OpenAPI document;
- ``clients.wire.act_body``: the client's request body (:func:`wire_value`).

The kind says how an option is validated, documented and sent: ``strategy`` (a strategy name),
``params`` (a strategy's parameters), ``members`` (snapshot indices), ``flag`` (true/false) and
``seed`` (an integer in [0, 2**64 - 1]). An option of an existing kind is one annotated key here
(plus the code that honours it); a new kind adds one entry per derived table.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Annotated, Any, TypedDict, get_args, get_origin, get_type_hints

MAX_SEED = 2**64 - 1
KINDS = ("strategy", "params", "members", "flag", "seed")


@dataclass(frozen=True)
class Option:
    """What an annotation of :class:`ActOptions` says of its key."""

    default: Any
    kind: str  # one of KINDS
    description: str
    always_sent: bool = False  # the client's body carries it even at its default


@dataclass(frozen=True)
class ActOption:
    """One option of the contract: its key and its :class:`Option`."""

    name: str
    default: Any
    kind: str
    description: str
    always_sent: bool


class ActOptions(TypedDict, total=False):
    """The options of an act request, the keys of ``POST /act`` besides the observations."""

    strategy: Annotated[
        str | None,
        Option(None, "strategy", "ensemble strategy (GET /info lists those valid here); null or "
               "absent: the bundle's default answer"),
    ]  # fmt: skip
    params: Annotated[
        dict[str, Any] | None,
        Option(None, "params", "parameters of the strategy in force, e.g. {'bins': 5} or "
               "{'h': 1e-4}"),
    ]  # fmt: skip
    members: Annotated[
        Sequence[int] | None,
        Option(None, "members", "a subset of the loaded members (their snapshot indices); null "
               "or absent: the ensemble members"),
    ]  # fmt: skip
    deterministic: Annotated[
        bool,
        Option(True, "flag", "true: each member's deterministic action; false: sample each "
               "member's action from its distribution with the request seed", always_sent=True),
    ]  # fmt: skip
    seed: Annotated[
        int | None,
        Option(None, "seed", "seeds sampling and vote tie breaks; deterministic requests "
               "default to 0"),
    ]  # fmt: skip
    return_members: Annotated[
        bool, Option(False, "flag", "also return each member's action (member_actions)")
    ]


def contract(options_type: type = ActOptions) -> tuple[ActOption, ...]:
    """The options a TypedDict of annotated keys declares, in declaration order.

    ``options_type`` is :class:`ActOptions`, or a TypedDict that extends it (how a test adds an
    option and sees it reach every derived table).
    """
    hints = get_type_hints(options_type, include_extras=True)
    options = []
    for name, hint in hints.items():
        meta = [a for a in get_args(hint)[1:] if isinstance(a, Option)]
        if get_origin(hint) is not Annotated or len(meta) != 1:
            raise TypeError(f"act option {name!r} must be annotated with one Option(...)")
        (option,) = meta
        if option.kind not in KINDS:
            raise ValueError(f"act option {name!r}: kind {option.kind!r} is not one of {KINDS}")
        options.append(
            ActOption(name, option.default, option.kind, option.description, option.always_sent)
        )
    return tuple(options)


ACT_OPTIONS: tuple[ActOption, ...] = contract()


def act_options(opts: Mapping[str, Any], options: Sequence[ActOption] = ACT_OPTIONS) -> ActOptions:
    """``opts`` with every option's default filled in; TypeError naming the valid ones for any
    other keyword (a misspelt option must not be dropped silently)."""
    names = [o.name for o in options]
    unknown = sorted(set(opts) - set(names))
    if unknown:
        raise TypeError(f"unknown act options {unknown}; valid: {names}")
    filled = {o.name: o.default for o in options}
    filled.update(opts)
    return filled  # type: ignore[return-value]


def _params(value: Any) -> Any:
    return dict(value) if value else None  # no params: left out


_WIRE: dict[str, Callable[[Any], Any]] = {
    "strategy": str,
    "params": _params,
    "members": lambda value: [int(k) for k in value],
    "flag": bool,
    "seed": int,
}


def wire_value(option: ActOption, value: Any) -> Any:
    """``value`` as the request body carries it; None: the body leaves the option out (it is at
    its default, and the option is not ``always_sent``)."""
    if value is None or (value == option.default and not option.always_sent):
        return None
    return _WIRE[option.kind](value)
