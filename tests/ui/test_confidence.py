"""Least confident first: the survey page's order, the review queue that follows it, the dashboard curve."""

from __future__ import annotations

import math
from typing import Any

import pytest

from tests.ui.server import Server

pytestmark = pytest.mark.browser


def test_least_confident_first_orders_the_grid_and_the_review_queue(page: Any, server: Server) -> None:
    sid = server.survey_id
    pairs_url = f"/api/surveys/{sid}/pairs"
    want = server.client.get(pairs_url, params={"order": "confidence", "limit": 1000}).json()
    by_time = server.client.get(pairs_url, params={"limit": 1000}).json()
    ids = [p["id"] for p in want["data"]]
    confidences = [p["confidence"] for p in want["data"] if p["confidence"] is not None]
    assert confidences == sorted(confidences) and len(set(confidences)) > 1
    assert ids != [p["id"] for p in by_time["data"]], "confidence order should differ from time order"
    page.goto(f"/surveys/{sid}")
    page.locator("#pair-grid a").first.wait_for()
    page.get_by_label("Order").select_option("confidence")
    page.get_by_role("button", name="Apply").click()
    page.wait_for_url("**order=confidence**")
    page.wait_for_function(
        "ids => [...document.querySelectorAll('#pair-grid a')].map(a => a.getAttribute('href')).join()"
        " === ids",
        arg=",".join(f"/pairs/{i}?order=confidence" for i in ids),
    )
    least = want["data"][0]
    assert f"conf {least['confidence']:.2f}" in page.locator("#pair-grid a").first.inner_text()
    page.get_by_role("link", name="Review the filtered set in order").click()
    page.wait_for_function("window.knotsReview && window.knotsReview.ready", timeout=15000)
    assert page.evaluate("document.body.dataset.pairId") == str(ids[0])
    page.wait_for_function("window.knotsReview.state.queue !== null")
    assert page.evaluate("window.knotsReview.state.queue") == ids
    # The box list shows each automatic box's confidence.
    auto_cells = page.locator("#box-rows tr.src-auto td:first-child").all_inner_texts()
    detail = server.client.get(f"/api/pairs/{ids[0]}").json()
    auto = [b["confidence"] for b in detail["boxes"] if b["source"] == "auto"]
    assert sorted(auto_cells) == sorted(f"auto {c:.2f}" for c in auto)
    assert math.prod(auto) == pytest.approx(least["confidence"])  # the pair's: the product of its boxes'
    page.locator("#next-btn").click()
    page.wait_for_function(f"document.body.dataset.pairId === '{ids[1]}'")
    assert page.locator("#pair-pos").inner_text().startswith(f"2 / {len(ids)}")


def test_dashboard_draws_the_confidence_curve_the_api_answers(page: Any, server: Server) -> None:
    page.goto(f"/surveys/{server.survey_id}/dashboard")
    page.wait_for_function("document.querySelector('#confidence-curve').chart !== undefined")
    curve = server.client.get(f"/api/surveys/{server.survey_id}/dashboard").json()["confidence_curve"]
    drawn = page.evaluate("JSON.parse(document.querySelector('#confidence-curve').dataset.chart)")
    assert drawn["at"] == curve["at"] and drawn["n_bad_boxes"] == curve["n_bad_boxes"]
    series = page.evaluate(
        "document.querySelector('#confidence-curve').chart.series.slice(1).map(s => s.label)"
    )
    assert series == ["least confident first", "random order"]
    data = page.evaluate("document.querySelector('#confidence-curve').chart.data")
    assert data[1] == [y or 0 for _, y in curve["points"]] and data[2] == [x for x, _ in curve["points"]]
    figure = page.locator("#confidence-figure").inner_text()
    assert (str(curve["n_bad_boxes"]) in figure) if curve["n_bad_boxes"] else ("No bad" in figure)
