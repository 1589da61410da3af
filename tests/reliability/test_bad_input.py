"""Bad input never yields a server error: schemathesis over the live schema, a msgpack decoder
fuzz, malformed WebSocket frames. The counts of cases tried are printed (``pytest -s``)."""

from __future__ import annotations

from fastapi.testclient import TestClient

from server.app import create_app
from server.settings import MiB, ServerSettings
from tests.reliability.fuzz import msgpack_fuzz, schemathesis_run, ws_fuzz
from tests.reliability.scenarios import TOKEN


def test_schemathesis_over_the_live_schema(server):
    figures, errors = schemathesis_run(server.url, TOKEN, max_examples=100)
    print(figures)
    assert errors == [], errors
    assert figures["cases"] >= 200 and figures.get("4xx", 0) > 0 and figures.get("2xx", 0) > 0
    assert server.alive() and server.server_errors() == 0


def test_msgpack_decoder_fuzz(pair):
    app = create_app(ServerSettings(bundle=pair[0]))
    with TestClient(app, raise_server_exceptions=False) as client:
        counts, errors = msgpack_fuzz(client, examples=150)
        assert client.get("/healthz").status_code == 200
    print(counts)
    assert errors == [], errors
    assert sum(counts.values()) >= 500


def test_malformed_websocket_frames(server):
    figures, errors = ws_fuzz(server.port, max_body_bytes=4 * MiB, random_cases=30)
    print(figures)
    assert errors == [], errors
    assert figures["cases"] >= 50 and figures["bad handshakes refused"] == 2
    assert server.alive() and server.server_errors() == 0
