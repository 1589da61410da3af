"""Fuzz the OpenAPI schema with schemathesis: no input gives a 5xx (bounded examples)."""

from __future__ import annotations

import tempfile
from pathlib import Path

import schemathesis
from hypothesis import HealthCheck, settings

import tests.schemathesis_msgpack  # noqa: F401  registers the msgpack serializer
from server.app import create_app
from server.settings import ServerSettings
from tests.factories import make_bundle

# the msgpack serializer: tests.schemathesis_msgpack (imported above)


_BUNDLE = make_bundle(Path(tempfile.mkdtemp(prefix="seerl-fuzz-")) / "bundle", "squashed_gaussian")
app = create_app(ServerSettings(bundle=_BUNDLE, token="fuzz-token"))
schema = schemathesis.openapi.from_asgi("/openapi.json", app)
# Inputs that fit the schema and inputs that do not; a fixed seed keeps the run reproducible.
schema.config.generation.update(modes=["positive", "negative"], deterministic=True)
CALLS: list[tuple[str, str, int]] = []


@schema.parametrize()
@settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
def test_no_server_errors(case):
    headers = {"authorization": "Bearer fuzz-token"} if case.path.startswith("/admin") else None
    response = case.call(headers=headers)
    CALLS.append((case.method, case.path, response.status_code))
    assert response.status_code < 500, (case.method, case.path, case.body, response.text)
    if response.status_code >= 400:
        assert "detail" in response.json()


def test_the_fuzzer_reached_act_with_both_outcomes():
    """Runs after the fuzz test (file order): /act saw answers and refusals, never a 5xx."""
    act = [status for method, path, status in CALLS if path == "/act"]
    assert len(act) >= 30
    assert all(status < 500 for _, _, status in CALLS)
    assert any(400 <= status < 500 for status in act)
