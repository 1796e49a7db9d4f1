"""Every page at 1366 x 768 and 1920 x 1080: no console error, nothing wider than the window,
the review page's panels side by side without overlapping, the help overlay's title in view.
Screenshots are saved under the test's tmp_path to look at."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.ui.server import Server, sign_in

pytestmark = pytest.mark.browser
SIZES = [(1366, 768), (1920, 1080)]


@pytest.fixture(params=SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def sized(request: pytest.FixtureRequest, browser: Any, server: Server) -> Iterator[Any]:
    """A signed-in page of one window size; console errors are collected in page.errors."""
    width, height = request.param
    context = browser.new_context(viewport={"width": width, "height": height}, base_url=server.url)
    sign_in(context, server.url)
    page = context.new_page()
    page.errors = []
    page.on("console", lambda m: page.errors.append(f"{page.url}: {m.text}") if m.type == "error" else None)
    page.on("pageerror", lambda e: page.errors.append(f"{page.url}: page error: {e}"))
    page.size = (width, height)
    yield page
    context.close()


def overlap(a: dict[str, float], b: dict[str, float]) -> bool:
    return (
        a["x"] < b["x"] + b["width"] - 1
        and b["x"] < a["x"] + a["width"] - 1
        and a["y"] < b["y"] + b["height"] - 1
        and b["y"] < a["y"] + a["height"] - 1
    )


def inside(box: dict[str, float], width: int, height: int) -> bool:
    return (
        box["x"] >= -1
        and box["y"] >= -1
        and box["x"] + box["width"] <= width + 1
        and box["y"] + box["height"] <= height + 1
    )


def no_horizontal_overflow(page: Any) -> None:
    width = page.evaluate("document.documentElement.scrollWidth")
    assert width <= page.size[0], f"{page.url} is {width} px wide in a {page.size[0]} px window"


def test_every_page_loads_without_console_errors_and_fits_the_width(
    sized: Any, server: Server, tmp_path: Path
) -> None:
    pid = server.client.get(f"/api/surveys/{server.survey_id}/pairs").json()["data"][0]["id"]
    pages = {
        "surveys": ("/", "tr[data-survey]"),
        "survey": (f"/surveys/{server.survey_id}", "#pair-grid a"),
        "review": (f"/pairs/{pid}", "body[data-ready='1']"),
        "dashboard": ("/dashboard", "table.table1"),
        "survey-dashboard": (f"/surveys/{server.survey_id}/dashboard", "table.table1"),
        "admin": ("/admin", "main"),
        "login": ("/login", "form"),
    }
    w, h = sized.size
    for name, (url, ready) in pages.items():
        sized.goto(url)
        sized.locator(ready).first.wait_for(timeout=30000)
        sized.wait_for_load_state("networkidle")
        sized.screenshot(path=str(tmp_path / f"{name}-{w}x{h}.png"))
        no_horizontal_overflow(sized)
    assert not sized.errors, sized.errors


def test_review_page_panels_fit_and_do_not_overlap(sized: Any, server: Server, tmp_path: Path) -> None:
    pid = server.client.get(f"/api/surveys/{server.survey_id}/pairs", params={"has_auto": "true"}).json()
    sized.goto(f"/pairs/{pid['data'][0]['id']}")
    sized.wait_for_function("window.knotsReview && window.knotsReview.ready", timeout=15000)
    w, h = sized.size
    sized.screenshot(path=str(tmp_path / f"review-{w}x{h}.png"))
    no_horizontal_overflow(sized)
    panels = {
        sel: sized.locator(sel).bounding_box()
        for sel in (".review-toolbar", "#optical-canvas", "#sonar-canvas", "aside.side")
    }
    for sel, box in panels.items():
        assert inside(box, w, h), (sel, box)
    names = list(panels)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            assert not overlap(panels[a], panels[b]), (a, panels[a], b, panels[b])
    # The images get most of the window.
    assert panels["#sonar-canvas"]["height"] >= 0.7 * h
    # The help overlay opens with its title in view and needs no scrolling.
    sized.keyboard.press("?")
    sized.locator("#help-dialog").wait_for(state="visible")
    sized.screenshot(path=str(tmp_path / f"help-{w}x{h}.png"))
    title = sized.locator("#help-title").bounding_box()
    dialog = sized.locator("#help-dialog").bounding_box()
    assert inside(title, w, h) and title["y"] >= dialog["y"], (title, dialog)
    assert inside(dialog, w, h), dialog
    sized.keyboard.press("Escape")
    # The display menu opens inside the window.
    sized.locator(".display-menu summary").click()
    popup = sized.locator(".display-popup").bounding_box()
    assert inside(popup, w, h), popup
    assert not sized.errors, sized.errors


def test_dashboard_layout(sized: Any, server: Server, tmp_path: Path) -> None:
    sized.goto(f"/surveys/{server.survey_id}/dashboard")
    sized.wait_for_function("['#hist', '#scatter', '#errors'].every(s => document.querySelector(s).chart)")
    w, h = sized.size
    sized.screenshot(path=str(tmp_path / f"dashboard-{w}x{h}.png"), full_page=True)
    no_horizontal_overflow(sized)
    cards = [sized.locator(".charts > .card").nth(i).bounding_box() for i in range(3)]
    for i in range(3):
        for j in range(i + 1, 3):
            assert not overlap(cards[i], cards[j]), (cards[i], cards[j])
    for sel in ("#hist", "#scatter", "#errors"):
        chart = sized.locator(f"{sel} .uplot").bounding_box()
        card = sized.locator(sel).bounding_box()
        assert chart["x"] + chart["width"] <= card["x"] + card["width"] + 1, (sel, chart, card)
    assert not sized.errors, sized.errors
