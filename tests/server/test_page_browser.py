"""The page in headless Chromium, served by a real ``seerl serve`` on 127.0.0.1.

Driven over the DevTools protocol (tests/server/cdp.py): the live panel must fill from /stats,
the form must answer with every strategy, and its table must equal POST /act for the same
observation. Skipped, with the install command, where no Chromium is found. A screenshot of the
page is kept under pytest's tmp dir; with SEERL_PAGE_SCREENSHOT=PATH it is also copied there
(docs/page.png is made that way).
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest

from seerl.embedded import embedded_bundles
from tests.factories import make_bundle
from tests.server.cdp import INSTALL_HINT, Browser, find_chromium
from tests.server.conftest import LiveServer

API_KEY = "page-browser-key-42"


@pytest.fixture(scope="module")
def browser(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Browser]:
    binary = find_chromium()
    if binary is None:
        pytest.skip(INSTALL_HINT)
    b = Browser(binary, tmp_path_factory.mktemp("chromium"))
    try:
        yield b
    finally:
        b.close()


def _serve(bundle: Path, *args: str) -> Iterator[LiveServer]:
    server = LiveServer(bundle, *args)
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture(scope="module")
def cartpole(browser) -> Iterator[LiveServer]:
    yield from _serve(embedded_bundles()["cartpole-a2c"])


@pytest.fixture(scope="module")
def pendulum_with_key(browser) -> Iterator[LiveServer]:
    yield from _serve(embedded_bundles()["pendulum-sac"], "--api-key", API_KEY)


@pytest.fixture(scope="module")
def image(browser, tmp_path_factory) -> Iterator[LiveServer]:
    bundle = make_bundle(tmp_path_factory.mktemp("image") / "cnn", "cnn_categorical", m_total=3,
                         selected=(0, 1, 2))  # fmt: skip
    yield from _serve(bundle)


def open_page(browser: Browser, server: LiveServer) -> None:
    browser.navigate(f"{server.url}/")
    browser.wait_for(
        "document.getElementById('live').dataset.state === 'filled'", what="the live panel"
    )


def form_ready(browser: Browser) -> None:
    browser.wait_for("!document.getElementById('act-submit').disabled", what="/info in the form")


def submit(browser: Browser) -> str:
    """Press the form's button; the result state once this try has finished (ok | error)."""
    before = browser.evaluate("window.seerlPage.tries")
    browser.click("#act-submit")
    browser.wait_for(f"window.seerlPage.tries > {before}", what="the answers")
    return browser.evaluate("document.getElementById('act-result').dataset.state")


ANSWERS_JS = """(() => ({
  strategies: [...document.querySelectorAll('#strategy-answers tbody tr')].map(r => ({
    strategy: r.dataset.strategy,
    text: r.cells[1].textContent,
    action: JSON.parse(r.cells[1].dataset.value),
    agreement: JSON.parse(r.cells[2].dataset.value),
  })),
  members: [...document.querySelectorAll('#member-actions tbody tr')].map(r => ({
    member: Number(r.dataset.member),
    actions: [...r.querySelectorAll('td.action')].map(td => JSON.parse(td.dataset.value)),
  })),
  observation: window.seerlPage.observation,
}))()"""


def check_table_against_act(browser: Browser, server: LiveServer, headers=None) -> list[str]:
    """The page's answer table equals POST /act (return_members) for the same observation."""
    shown = browser.evaluate(ANSWERS_JS)
    info = httpx.get(f"{server.url}/info", headers=headers).json()
    strategies = [s["name"] for s in info["strategies"]]
    assert [row["strategy"] for row in shown["strategies"]] == strategies
    discrete = info["action_space"]["type"] == "discrete"
    for row in shown["strategies"]:
        expected = httpx.post(
            f"{server.url}/act",
            json={"observation": shown["observation"], "strategy": row["strategy"],
                  "return_members": True},
            headers=headers,
        ).json()  # fmt: skip
        if discrete:
            assert row["action"] == expected["action"] and row["text"] == str(expected["action"])
        else:
            np.testing.assert_allclose(row["action"], expected["action"], rtol=1e-6, atol=1e-7)
        assert row["agreement"] == pytest.approx(expected["agreement"], abs=1e-9)
        assert [m["member"] for m in shown["members"]] == expected["members"]
        for member, want in zip(shown["members"], expected["member_actions"], strict=True):
            np.testing.assert_allclose(member["actions"][0], want, rtol=1e-6, atol=1e-7)
    return strategies


def wait_for_live_counts(browser: Browser, strategies: list[str]) -> None:
    """The live panel, refreshed from /stats, counts the page's own requests per strategy."""
    names = json.dumps(strategies)
    browser.wait_for(
        f"(() => {{ const rows = {{}};"
        " for (const r of document.querySelectorAll('#live-table tbody tr[data-strategy]'))"
        "   rows[r.dataset.strategy] = Number(r.cells[1].textContent);"
        f" return {names}.every(s => rows[s] >= 1); }})()",
        what="the live panel to count every strategy",
    )


def keep_screenshot(browser: Browser, path: Path) -> None:
    browser.screenshot(path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000
    target = os.environ.get("SEERL_PAGE_SCREENSHOT")
    if target:
        shutil.copyfile(path, target)


def test_discrete_bundle_typed_observation(browser, cartpole, tmp_path):
    open_page(browser, cartpole)
    # five snapshots and their weight average
    assert browser.evaluate("document.querySelectorAll('#members-table tbody tr').length") == 6
    form_ready(browser)
    browser.fill("#observation", "[0.02, -0.3, 0.05, 0.4]")
    assert submit(browser) == "ok"
    assert browser.evaluate("window.seerlPage.observation") == [0.02, -0.3, 0.05, 0.4]
    assert browser.evaluate("document.getElementById('act-error').hidden") is True
    strategies = check_table_against_act(browser, cartpole)
    assert strategies == ["majority_vote", "soft_vote"]
    wait_for_live_counts(browser, strategies)
    keep_screenshot(browser, tmp_path / "page-cartpole.png")


@pytest.mark.parametrize(
    ("typed", "seed", "status", "fragment"),
    [
        ("[1.0, 2.0]", "", 422, "shape"),
        ("not json", "", 400, "JSON"),
        ("", "", 400, "JSON"),
        ("[0.0, 0.0, 0.0, 0.0]", "-1", 422, "seed"),
        ("[0.0, 0.0, 0.0, 0.0]", "x", 422, "seed"),
    ],
)
def test_bad_inputs_show_the_servers_message(browser, cartpole, typed, seed, status, fragment):
    open_page(browser, cartpole)
    form_ready(browser)
    browser.fill("#observation", typed)
    browser.fill("#seed", seed)
    assert submit(browser) == "error"
    body = browser.evaluate("window.seerlPage.body")
    refused = httpx.post(
        f"{cartpole.url}/act", content=body, headers={"content-type": "application/json"}
    )
    assert refused.status_code == status
    detail = refused.json()["detail"]
    assert fragment in detail
    shown = browser.evaluate("document.getElementById('act-error').textContent")
    assert browser.evaluate("document.getElementById('act-error').hidden") is False
    assert f"HTTP {status}: {detail}" in shown
    # a good observation afterwards clears the message and answers
    browser.fill("#observation", "[0.0, 0.0, 0.0, 0.0]")
    browser.fill("#seed", "")
    assert submit(browser) == "ok"
    assert browser.evaluate("document.getElementById('act-error').hidden") is True


def test_continuous_bundle_behind_an_api_key(browser, pendulum_with_key, tmp_path):
    server = pendulum_with_key
    html = httpx.get(f"{server.url}/").text
    assert API_KEY not in html and 'id="members-table"' not in html
    open_page(browser, server)
    assert browser.evaluate("document.getElementById('auth').hidden") is False
    assert browser.evaluate("document.getElementById('act-submit').disabled") is True

    browser.fill("#api-key", "wrong-key")
    browser.click("#api-key-use")
    browser.wait_for(
        "document.getElementById('auth-status').textContent.includes('HTTP 401')",
        what="the 401 message",
    )
    assert "X-API-Key" in browser.evaluate("document.getElementById('auth-status').textContent")

    browser.fill("#api-key", API_KEY)
    browser.click("#api-key-use")
    browser.wait_for("document.querySelectorAll('#members-table tbody tr').length === 6",
                     what="the bundle fragment")  # fmt: skip
    form_ready(browser)
    browser.click("#randomise")
    typed = json.loads(browser.evaluate("document.getElementById('observation').value"))
    low, high = np.array([-1.0, -1.0, -8.0]), np.array([1.0, 1.0, 8.0])
    assert len(typed) == 3 and np.all(low <= typed) and np.all(typed <= high)
    assert submit(browser) == "ok"
    strategies = check_table_against_act(browser, server, headers={"X-API-Key": API_KEY})
    assert "density" in strategies and "majority_vote" not in strategies
    wait_for_live_counts(browser, strategies)
    assert API_KEY not in browser.evaluate("document.documentElement.outerHTML")
    keep_screenshot(browser, tmp_path / "page-pendulum.png")


def test_image_observations_are_random_only(browser, image, tmp_path):
    open_page(browser, image)
    form_ready(browser)
    assert browser.evaluate("document.getElementById('observation').disabled") is True
    assert "random observations only" in browser.evaluate(
        "document.getElementById('obs-help').textContent"
    )
    assert submit(browser) == "ok"
    obs = np.asarray(browser.evaluate("window.seerlPage.observation"))
    assert obs.shape == (4, 84, 84) and obs.min() >= 0 and obs.max() <= 255
    assert np.array_equal(obs, obs.round())  # uint8 values
    check_table_against_act(browser, image)
    first = obs
    browser.click("#randomise")
    assert submit(browser) == "ok"
    assert not np.array_equal(np.asarray(browser.evaluate("window.seerlPage.observation")), first)
    check_table_against_act(browser, image)
