"""In Chromium against a real server with login on: sign in, see the admin page, the review page's history."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from sqlmodel import Session

from app.config import Settings
from app.db import engine_for
from app.services.ingest import ingest_bundle
from tests.robustness import live
from tests.support.accounts import bearer, make_user
from tests.support.bundles import make_bundle
from tests.ui.server import CHROMIUM, CHROMIUM_ARGS

PASSWORD = "correct horse battery"


@pytest.fixture(scope="module")
def site(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict]:  # type: ignore[type-arg]
    if request.config.getoption("--db") == "postgres":
        request.getfixturevalue("server_run").hold_rows(request)  # the users serve every test here
    work = tmp_path_factory.mktemp("auth-ui")
    settings = Settings(data_dir=work / "data", workers=1)
    settings.ensure_dirs()
    token = make_user(settings.db_url, "ada", "admin", PASSWORD)
    make_user(settings.db_url, "vic", "viewer", PASSWORD)
    with Session(engine_for(settings.db_url)) as session:
        survey = ingest_bundle(session=session, settings=settings, path=make_bundle(work / "bundle", 4))
    port, log = live.free_port(), work / "server.log"
    server = live.start(settings.data_dir, port, log)
    base = f"http://127.0.0.1:{port}"
    try:
        live.wait_up(base, server, log)
        api = httpx.Client(base_url=base, headers=bearer(token))
        pair_id = api.get(f"/api/surveys/{survey.id}/pairs").json()["data"][0]["id"]
        box = api.post(
            f"/api/pairs/{pair_id}/boxes",
            json={"modality": "sonar", "label": "pot", "x0": 4, "y0": 10, "x1": 12, "y1": 40},
        ).json()
        api.patch(f"/api/boxes/{box['id']}", json={"version": 1, "x1": 20})
        yield {"base": base, "pair_id": pair_id, "box_id": box["id"], "api": api}
    finally:
        live.kill(server, 15)


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} is not installed (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    os.environ.setdefault("PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD", "1")
    with sync_playwright() as pw:
        chromium = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        yield chromium
        chromium.close()


def _page(browser, site):  # type: ignore[no-untyped-def]
    context = browser.new_context(viewport={"width": 1366, "height": 768}, base_url=site["base"])
    page = context.new_page()
    page.errors = []
    page.on("pageerror", lambda e: page.errors.append(str(e)))
    return context, page


def _sign_in(page, name: str, target: str) -> None:  # type: ignore[no-untyped-def]
    page.goto(target)
    page.wait_for_url("**/login?next=*")
    page.get_by_label("User name").fill(name)
    page.get_by_label("Password").fill(PASSWORD)
    page.get_by_role("button", name="Sign in").click()


@pytest.mark.browser
def test_sign_in_then_history_panel_restores_a_box(browser, site) -> None:  # type: ignore[no-untyped-def]
    context, page = _page(browser, site)
    _sign_in(page, "ada", f"/pairs/{site['pair_id']}")
    page.wait_for_url(f"**/pairs/{site['pair_id']}")
    page.locator("#history-panel summary").click()
    entries = page.locator("#history-list li")
    entries.filter(has_text="update").first.wait_for()
    assert "ada" in entries.first.inner_text()
    # The box as first drawn: its "create" entry; the newest entry is the current state and has no button.
    assert entries.filter(has_text="update").first.get_by_role("button").count() == 0
    entries.filter(has_text="create").first.get_by_role("button").click()
    # The page shows the restored box in place (no reload).
    page.wait_for_function(
        f"window.knotsReview.api.boxes().some(b => b.id === {site['box_id']} && b.x1 === 12)"
    )
    box = site["api"].get(f"/api/boxes/{site['box_id']}").json()
    assert box["version"] == 3 and box["x1"] == 12
    assert page.errors == []
    context.close()


@pytest.mark.browser
def test_admin_page_for_admins_only(browser, site) -> None:  # type: ignore[no-untyped-def]
    context, page = _page(browser, site)
    _sign_in(page, "ada", "/admin")
    page.wait_for_url("**/admin")
    page.locator("#user-rows tr", has_text="vic").wait_for()
    page.get_by_label("Name", exact=True).fill("newbie")
    page.locator("#add-user button[type=submit]").click()
    page.locator("#add-result", has_text="password").wait_for()
    assert site["api"].get("/api/users").json()["count"] == 3
    assert page.errors == []
    context.close()
    context, page = _page(browser, site)
    _sign_in(page, "vic", "/admin")
    page.wait_for_url("**/admin")
    assert "Not allowed" in page.content() and "admin role" in page.content()
    context.close()
