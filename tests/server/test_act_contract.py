"""The /act options are declared once (``seerl.act_contract.ActOptions``) and every table derives
from it: the server's validation, the OpenAPI body, the act methods' keywords and the client's
body. An option added to the declaration reaches all four; the shipped tables list exactly the
declared options."""

from __future__ import annotations

from typing import Annotated

import pytest
from pydantic import ValidationError

from clients.wire import act_body
from seerl.act_contract import ACT_OPTIONS, ActOptions, Option, act_options, contract
from seerl.served import ServedEnsemble
from server.openapi import act_schemas
from server.schemas import ActRequest, act_request_model
from server.settings import ServerSettings
from tests.server.conftest import observations


class WithClip(ActOptions, total=False):
    clip: Annotated[bool, Option(False, "flag", "clip the ensemble action to the action box")]


EXTENDED = contract(WithClip)
NAMES = [o.name for o in ACT_OPTIONS]


def test_the_declaration_lists_the_options_in_order_with_their_defaults():
    assert NAMES == ["strategy", "params", "members", "deterministic", "seed", "return_members"]
    assert act_options({}) == {
        "strategy": None,
        "params": None,
        "members": None,
        "deterministic": True,
        "seed": None,
        "return_members": False,
    }
    assert [o.name for o in EXTENDED] == [*NAMES, "clip"]


def test_an_added_option_reaches_the_act_methods_keywords():
    assert act_options({"clip": True}, EXTENDED)["clip"] is True
    assert act_options({}, EXTENDED)["clip"] is False
    with pytest.raises(TypeError, match=r"unknown act options \['clip'\]; valid: \["):
        act_options({"clip": True})  # the shipped contract has no such option


def test_an_added_option_reaches_the_servers_validation():
    model = act_request_model(EXTENDED)
    assert vars(model.model_validate({"observation": [0.0], "clip": True}))["clip"] is True
    assert vars(model.model_validate({"observation": [0.0]}))["clip"] is False
    with pytest.raises(ValidationError, match="clip"):
        model.model_validate({"observation": [0.0], "clip": "yes"})  # a flag is true/false
    with pytest.raises(ValidationError, match="extra"):
        ActRequest.model_validate({"observation": [0.0], "clip": True})


def test_an_added_option_reaches_the_openapi_body(bundles):
    loaded = ServedEnsemble.load(bundles["squashed_gaussian"])
    settings = ServerSettings(bundle=str(bundles["squashed_gaussian"]))
    shipped = act_schemas(loaded, settings)["ActRequest"]["properties"]
    # the contract's options, and the server's own `episode` (strategy auto, docs/auto.md)
    assert sorted(shipped) == sorted(["observation", "observations", "episode", *NAMES])
    extended = act_schemas(loaded, settings, EXTENDED)["ActRequest"]["properties"]
    assert extended["clip"] == {
        "type": "boolean",
        "default": False,
        "description": "clip the ensemble action to the action box",
    }
    assert {k: v for k, v in extended.items() if k != "clip"} == shipped


def test_an_added_option_reaches_the_clients_body():
    obs = observations("squashed_gaussian", 1)[0]
    body = act_body("observation", obs, contract=EXTENDED, clip=True)
    assert body["clip"] is True
    assert "clip" not in act_body("observation", obs, contract=EXTENDED)  # left at its default


def test_the_clients_body_sends_every_option_it_is_given_and_the_server_accepts_it():
    obs = observations("squashed_gaussian", 1)[0]
    given = {
        "strategy": "density",
        "params": {"bins": 5},
        "members": [0, 2],
        "deterministic": False,
        "seed": 3,
        "return_members": True,
    }
    body = act_body("observation", obs, **given)  # type: ignore[arg-type]
    assert sorted(body) == sorted(["observation", *NAMES])
    assert {k: body[k] for k in given} == given
    assert act_body("observation", obs).keys() == {"observation", "deterministic"}
    request = vars(ActRequest.model_validate({**body, "observation": obs.tolist()}))
    assert {k: request[k] for k in given} == given
