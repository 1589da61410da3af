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


OUTCOMES: list[int] = []


@pytest.fixture(scope="module")
def client(bundles):
    with serve_in_process(bundles["squashed_gaussian"]) as c:
        yield c


@given(payload=valid | mutated)
@settings(
    max_examples=150, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True
)
def test_near_valid_bodies_never_5xx(client, payload):
    # NaN/Infinity literals on purpose: Python's json writes them, the server must refuse them
    r = client.post(
        "/act", content=json.dumps(payload), headers={"content-type": "application/json"}
    )
    assert r.status_code in (200, 422), (payload, r.text)
    OUTCOMES.append(r.status_code)
    if r.status_code == 200:
        data = r.json()
        assert data["bundle"] and ("action" in data) != ("actions" in data)
        agreement = data["agreement"]
        values = agreement if isinstance(agreement, list) else [agreement]
        assert all(0.0 <= a <= 1.0 for a in values)
    else:
        assert r.json()["detail"]


def test_the_property_test_saw_both_outcomes():
    """Runs after it (file order): the generator reaches valid bodies as well as invalid ones."""
    assert OUTCOMES.count(200) >= 10 and OUTCOMES.count(422) >= 10
