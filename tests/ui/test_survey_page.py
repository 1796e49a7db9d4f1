"""The survey page: an export's Delete button, and frame and job times shown as dates."""

from __future__ import annotations

import re
from collections.abc import Iterator
from datetime import UTC, datetime
from typing import Any

import pytest

from tests.ui.server import Server, sign_in


@pytest.fixture
def utc_page(browser: Any, server: Server) -> Iterator[Any]:
    """A signed-in 1366x768 page in UTC, so the dates it shows can be compared; no JavaScript errors."""
    context = browser.new_context(
        viewport={"width": 1366, "height": 768}, base_url=server.url, timezone_id="UTC"
    )
    sign_in(context, server.url)
    page = context.new_page()
    errors: list[str] = []
    page.on("console", lambda m: errors.append(f"console.{m.type}: {m.text}") if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(f"page error: {e}"))
    yield page
    context.close()
    assert not errors, f"JavaScript errors in the page: {errors}"


def _export_from_the_page(page: Any, server: Server, fmt: str) -> Any:
    """Start an export with the page's form; the job row once it is done."""
    before = server.client.get("/api/jobs", params={"survey_id": server.survey_id}).json()["data"]
    newest_before = max((j["id"] for j in before), default=0)
    page.get_by_label("Format").select_option(fmt)
    page.locator("#export-form").get_by_role("button", name="Export").click()
    page.wait_for_function(
        "(n) => { const li = document.querySelector('.job-list li[data-job]');"
        " return li && Number(li.dataset.job) > n && li.dataset.status === 'done'; }",
        arg=newest_before,
        timeout=60000,
    )
    return page.locator(".job-list li[data-job]").first


@pytest.mark.browser
def test_delete_button_removes_an_export_after_asking(utc_page: Any, server: Server) -> None:
    page = utc_page
    page.goto(f"/surveys/{server.survey_id}")
    row = _export_from_the_page(page, server, "coco")
    job_id = int(row.get_attribute("data-job"))
    assert row.get_by_role("link", name="Download .zip").is_visible()
    assert re.search(r"coco \d+ kB", row.inner_text()), row.inner_text()
    delete = row.get_by_role("button", name=f"Delete export #{job_id}")

    page.once("dialog", lambda dialog: dialog.dismiss())  # changed their mind: nothing happens
    delete.click()
    assert row.is_visible() and server.client.get(f"/api/jobs/{job_id}/download").status_code == 200

    asked: list[str] = []
    page.once("dialog", lambda dialog: (asked.append(dialog.message), dialog.accept()))
    delete.click()
    page.locator(f".job-list li[data-job='{job_id}']").wait_for(state="detached")
    assert asked and f"export #{job_id}" in asked[0]
    assert server.client.get(f"/api/jobs/{job_id}").status_code == 404
    assert server.client.get(f"/api/jobs/{job_id}/download").status_code == 404
    page.reload()
    page.locator("#pair-grid a").first.wait_for()
    assert page.locator(f".job-list li[data-job='{job_id}']").count() == 0  # gone for good


@pytest.mark.browser
def test_pair_cards_and_jobs_show_dates_not_epoch_seconds(utc_page: Any, server: Server) -> None:
    page = utc_page
    page.goto(f"/surveys/{server.survey_id}")
    page.locator("#pair-grid a").first.wait_for()
    pairs = server.client.get(f"/api/surveys/{server.survey_id}/pairs", params={"limit": 1000}).json()["data"]
    first = datetime.fromtimestamp(pairs[0]["timestamp_s"], UTC)
    assert pairs[0]["timestamp_s"] > 1e9  # the simulator's clock is the Unix epoch
    page.wait_for_function("document.querySelector('#pair-count').textContent.includes('recorded')")
    assert f"recorded {first:%Y-%m-%d}" in page.locator("#pair-count").inner_text()
    shown = page.locator("#pair-grid a .when").all_inner_texts()
    for pair, text in zip(pairs, shown, strict=True):
        moment = datetime.fromtimestamp(pair["timestamp_s"], UTC)
        hundredths = int(pair["timestamp_s"] % 1 * 100 + 1e-6)
        clock = f"{moment:%H:%M:%S}.{hundredths:02d}"
        expected = clock if moment.date() == first.date() else f"{moment:%Y-%m-%d} {clock}"
        assert text == f"#{pair['index']} · {expected}"
    assert not re.search(r"\d{9,}", page.locator("#pair-grid").inner_text())  # no epoch seconds left
    title = page.locator("#pair-grid a .when").first.get_attribute("title")
    assert title.startswith(f"{first:%Y-%m-%d %H:%M:%S}") and "UTC" in title

    row = _export_from_the_page(page, server, "coco")
    job = server.client.get(f"/api/jobs/{row.get_attribute('data-job')}").json()
    finished = datetime.fromisoformat(job["finished_at"]).replace(tzinfo=UTC)
    assert f"finished {finished:%Y-%m-%d %H:%M}" in row.inner_text()
