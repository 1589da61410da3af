"""Fuzz a real server (uvicorn on 127.0.0.1) from its OpenAPI schema with every schemathesis check.

``/openapi.json`` is generated from the loaded bundle, so besides "no 5xx", documented status
codes, content types and response schemas, schemathesis also checks that bodies which fit the
schema are accepted (2xx) and bodies which do not are refused (4xx): the schema and the server's
validation must say the same thing.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import httpx
import numpy as np
import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from schemathesis import GenerationMode

import tests.schemathesis_msgpack  # noqa: F401  registers the msgpack serializer
from server.app import create_app
from server.runtime import load
from server.settings import ServerSettings
from tests.factories import make_bundle
from tests.server.conftest import LiveServer

TOKEN = "fuzz-token"
ADMIN = {"authorization": f"Bearer {TOKEN}"}
# schemathesis needs the schema when pytest collects the tests (its fixture-based loader does not
# run on this pytest), so the bundle is made and its document generated here; the server the
# cases are sent to serves the same bundle, and `fuzz_server` checks it serves the same document.
_BUNDLE = make_bundle(Path(tempfile.mkdtemp(prefix="seerl-fuzz-")) / "bundle", "squashed_gaussian")


def _document() -> dict:
    app = create_app(ServerSettings(bundle=_BUNDLE, token=TOKEN))
    app.state.seerl.runtime.set(load(_BUNDLE))  # what the lifespan does, without serving
    return app.openapi()


# GET /model.onnx exports a graph per distinct query (seconds each): its inputs are covered by
# tests/server/test_model_onnx.py instead of 60 generated cases here.
schema = schemathesis.openapi.from_dict(_document()).exclude(path="/model.onnx")
# Inputs that fit the schema and inputs that do not; a fixed seed keeps the run reproducible.
schema.config.generation.update(modes=["positive", "negative"], deterministic=True)


@pytest.fixture(scope="module")
def fuzz_server():
    server = LiveServer(_BUNDLE, "--token", TOKEN)
    try:
        served = httpx.get(f"{server.url}/openapi.json", timeout=10).json()
        assert served == schema.raw_schema  # the cases fit what this server publishes
        yield server
    finally:
        server.stop()


@schema.parametrize()
@settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
def test_every_schemathesis_check_passes(fuzz_server, case):
    headers = ADMIN if case.path.startswith("/admin") else None
    case.call_and_validate(base_url=fuzz_server.url, headers=headers, timeout=30)


@given(data=st.data())
@settings(max_examples=1, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
def test_schema_valid_act_bodies_are_answered_and_invalid_ones_refused(fuzz_server, data):
    """Not vacuous: bodies drawn from the schema reach /act, and get answers that fit them."""
    act = schema["/act"]["POST"]
    for _ in range(20):
        case = data.draw(act.as_strategy(generation_mode=GenerationMode.POSITIVE))
        response = case.call(base_url=fuzz_server.url, timeout=30)
        assert response.status_code == 200, (case.body, response.text)
        if case.media_type == "application/json":
            body = case.body
            answer = response.json()
            if body.get("observations") is not None:
                assert len(answer["actions"]) == len(body["observations"])
            else:
                assert np.shape(answer["action"]) == (1,)  # the bundle's action shape
            assert set(answer["members"]) <= {0, 1, 2, 3, 4}
    refused = []
    for _ in range(20):
        case = data.draw(act.as_strategy(generation_mode=GenerationMode.NEGATIVE))
        status = case.call(base_url=fuzz_server.url, timeout=30).status_code
        assert status < 500, case.body
        refused.append(400 <= status < 500)
    assert sum(refused) >= 10
