"""Fixtures for the browser tests: one real server with a simulated survey, one headless Chromium."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.ui.server import CHROMIUM, CHROMIUM_ARGS, Server, sign_in, start_server


@pytest.fixture(scope="session")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    srv = start_server(tmp_path_factory.mktemp("ui"), pairs=16, seed=3)
    yield srv
    srv.stop()


@pytest.fixture(scope="session")
def browser() -> Iterator[object]:
    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} is not installed (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    os.environ.setdefault("PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD", "1")
    with sync_playwright() as pw:
        chromium = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        yield chromium
        chromium.close()


@pytest.fixture
def page(browser: object, server: Server) -> Iterator[object]:
    """A fresh 1366x768 page; the test fails if the page logs a JavaScript error."""
    context = browser.new_context(viewport={"width": 1366, "height": 768}, base_url=server.url)  # type: ignore[attr-defined]
    sign_in(context, server.url)
    pg = context.new_page()
    errors: list[str] = []
    pg.on("console", lambda m: errors.append(f"console.{m.type}: {m.text}") if m.type == "error" else None)
    pg.on("pageerror", lambda e: errors.append(f"page error: {e}"))
    pg.errors = errors
    pg.expected_statuses = set()  # a test that provokes e.g. a 409 on purpose lists it here
    yield pg
    context.close()
    unexpected = [
        e
        for e in errors
        if not any(f"responded with a status of {code} " in e for code in pg.expected_statuses)
    ]
    assert not unexpected, f"JavaScript errors in the page: {unexpected}"
