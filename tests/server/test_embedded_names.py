"""`seerl serve NAME` serves the embedded bundle of that name when no such path exists."""

from __future__ import annotations

from pathlib import Path

import pytest

from seerl.embedded import embedded_bundle, embedded_bundles
from server.runtime import resolve_bundle_path


@pytest.mark.parametrize("name", sorted(embedded_bundles()))
def test_a_shipped_name_resolves_to_its_bundle(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no directory of that name here
    assert resolve_bundle_path(name) == embedded_bundle(name)


def test_an_existing_directory_wins_over_a_shipped_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "cartpole-a2c").mkdir()
    assert resolve_bundle_path("cartpole-a2c") == Path("cartpole-a2c")


def test_other_paths_are_returned_as_given(tmp_path):
    missing = tmp_path / "nope"
    assert resolve_bundle_path(str(missing)) == missing
    assert resolve_bundle_path(None) == embedded_bundle()
