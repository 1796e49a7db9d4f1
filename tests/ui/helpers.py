"""Driving the review page: aim the mouse at stored pixel coordinates and read the database."""

from __future__ import annotations

from typing import Any

from tests.ui.server import Server

R = "window.knotsReview.api"


def open_review(page: Any, pair_id: int, query: str = "", *, fit: bool = True) -> None:
    """Open a pair's review page; with `fit` the sonar pane then shows the whole frame (key 0)
    instead of the first view framing the boxes, so tests can aim at any stored pixel."""
    page.goto(f"/pairs/{pair_id}{query}")
    page.wait_for_function("window.knotsReview && window.knotsReview.ready", timeout=15000)
    if fit:
        page.keyboard.press("0")


def point(page: Any, pane: str, x: float, y: float) -> tuple[float, float]:
    px, py = page.evaluate(f"{R}.pagePoint('{pane}', {x}, {y})")
    return float(px), float(py)


def drag(
    page: Any, pane: str, start: tuple[float, float], end: tuple[float, float], *, hold: str | None = None
) -> None:
    """Press at one stored-pixel point and release at another, moving in small steps like a hand
    (holding the key `hold`, e.g. "Shift", throughout)."""
    x0, y0 = point(page, pane, *start)
    x1, y1 = point(page, pane, *end)
    page.mouse.move(x0, y0)
    if hold:
        page.keyboard.down(hold)
    page.mouse.down()
    page.mouse.move(x1, y1, steps=6)
    page.mouse.up()
    if hold:
        page.keyboard.up(hold)


def settle(page: Any) -> None:
    """Wait until every edit the page made has been answered by the server."""
    page.evaluate(f"{R}.settle()")
    page.wait_for_function(f"{R}.pending() === 0", timeout=10000)


def db_boxes(
    server: Server, pair_id: int, source: str = "manual", modality: str = "sonar"
) -> list[dict[str, Any]]:
    detail = server.client.get(f"/api/pairs/{pair_id}").json()
    return [b for b in detail["boxes"] if b["source"] == source and b["modality"] == modality]


def xyxy(box: dict[str, Any]) -> tuple[float, float, float, float]:
    return (box["x0"], box["y0"], box["x1"], box["y1"])


def selected(page: Any) -> dict[str, Any] | None:
    return page.evaluate(f"{R}.selected()")
