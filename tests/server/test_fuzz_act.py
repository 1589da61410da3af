"""Property test of /act near the valid region: almost-right bodies are 200 or a 4xx, never 5xx."""

from __future__ import annotations

import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from seerl.strategies import STRATEGIES
from tests.server.conftest import serve_in_process

floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    st.integers(-(2**70), 2**70),
    st.booleans(),
)
observation = st.one_of(
    st.lists(floats, min_size=3, max_size=3),
    st.lists(floats, min_size=0, max_size=5),
    floats,
    st.none(),
    st.text(max_size=3),
)
finite = st.floats(-1e6, 1e6, width=32)
valid = st.fixed_dictionaries(
    {"observation": st.lists(finite, min_size=3, max_size=3)},
    optional={
        "strategy": st.sampled_from(["average", "elimination", "weighted_average"]),
        "members": st.lists(st.sampled_from([2, 3, 4]), min_size=1, max_size=3, unique=True),
        "deterministic": st.booleans(),
        "seed": st.integers(0, 2**64 - 1),
        "return_members": st.booleans(),
    },
) | st.fixed_dictionaries(
    {
        "observations": st.lists(st.lists(finite, min_size=3, max_size=3), min_size=1, max_size=4),
        "strategy": st.just("binning"),
        "params": st.fixed_dictionaries({}, optional={"bins": st.integers(1, 12)}),
    }
)
mutated = st.fixed_dictionaries(
    {},
    optional={
        "observation": observation,
        "observations": st.lists(observation, min_size=0, max_size=4),
        "strategy": st.one_of(
            st.sampled_from(sorted(STRATEGIES)), st.text(max_size=5), st.integers()
        ),
        "params": st.one_of(
            st.none(),
            st.dictionaries(
                st.sampled_from(["bins", "h", "x"]),
                st.one_of(st.integers(-3, 20), st.floats(allow_nan=True), st.text(max_size=2)),
                max_size=2,
            ),
        ),
        "members": st.one_of(st.none(), st.lists(st.integers(-1, 6), max_size=4), st.integers()),
        "deterministic": st.one_of(st.booleans(), st.integers(0, 1)),
        "seed": st.one_of(st.none(), st.integers(-2, 2**65)),
        "return_members": st.booleans(),
    },
)


@pytest.fixture(scope="module")
def client(bundles):
    with serve_in_process(bundles["squashed_gaussian"]) as c:
        yield c


def _post_and_check(client, payload: dict) -> int:
    """POST /act with `payload`; check a 200 is a well-formed answer and a 422 says why."""
    # NaN/Infinity literals on purpose: Python's json writes them, the server must refuse them
    r = client.post(
        "/act", content=json.dumps(payload), headers={"content-type": "application/json"}
    )
    assert r.status_code in (200, 422), (payload, r.text)
    if r.status_code == 200:
        data = r.json()
        assert data["bundle"] and ("action" in data) != ("actions" in data)
        agreement = data["agreement"]
        values = agreement if isinstance(agreement, list) else [agreement]
        assert all(0.0 <= a <= 1.0 for a in values)
    else:
        assert r.json()["detail"]
    return r.status_code


def test_near_valid_bodies_never_5xx_and_reach_both_outcomes(client):
    outcomes: list[int] = []

    @given(payload=valid | mutated)
    @settings(
        max_examples=150, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True
    )
    def post(payload):
        outcomes.append(_post_and_check(client, payload))

    post()
    # The generator reaches valid bodies as well as invalid ones, so both branches were checked.
    assert outcomes.count(200) >= 10 and outcomes.count(422) >= 10, outcomes
