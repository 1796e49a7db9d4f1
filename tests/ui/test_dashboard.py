"""The dashboard's layout and charts at a laptop's width: issue 15, bugs 2 and 3."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from tests.ui.server import Server

pytestmark = pytest.mark.browser
CHARTS = ("#hist", "#scatter", "#errors")


def overlap(a: dict[str, float], b: dict[str, float]) -> bool:
    return (
        a["x"] < b["x"] + b["width"] - 1
        and b["x"] < a["x"] + a["width"] - 1
        and a["y"] < b["y"] + b["height"] - 1
        and b["y"] < a["y"] + a["height"] - 1
    )


def chart(page: Any, sel: str) -> dict[str, Any]:
    """What the chart in `sel` draws: its data, the y ticks and their labels, and where its parts are."""
    return page.evaluate(
        """sel => { const node = document.querySelector(sel), u = node.chart;
        const box = (n) => { const r = n.getBoundingClientRect();
          return {x: r.x, y: r.y, width: r.width, height: r.height}; };
        return { summary: JSON.parse(node.dataset.chart), series: u.series.slice(1).map(s => s.label),
          ySplits: u.axes[1]._splits, yValues: u.axes[1]._values, xValues: u.axes[0]._values,
          xSplits: u.axes[0]._splits,
          node: box(node), plot: box(u.over), legend: box(u.root.querySelector('.u-legend')),
          root: box(u.root) }; }""",
        sel,
    )


def test_compare_runs_fits_the_window_and_the_histogram_shows_every_run(
    page: Any, server: Server, tmp_path: Path
) -> None:
    page.goto(f"/surveys/{server.survey_id}/dashboard")
    page.locator("table.table1").first.wait_for()
    page.locator("#dash-compare").select_option("paper,default")
    page.get_by_role("button", name="Show").click()
    page.wait_for_function("document.querySelectorAll('table.table1').length === 3", timeout=60000)
    page.screenshot(path=str(tmp_path / "dashboard-compare-1366.png"), full_page=True)
    width = page.evaluate("document.documentElement.scrollWidth")
    assert width <= 1366, f"the page is {width} px wide in a 1366 px window"
    tables = [page.locator("#tables > div").nth(i).bounding_box() for i in range(3)]
    for i in range(3):
        assert tables[i]["x"] + tables[i]["width"] <= 1366
        for j in range(i + 1, 3):
            assert not overlap(tables[i], tables[j]), (tables[i], tables[j])
    # A table wider than its box scrolls inside it, never over its neighbour.
    for i in range(3):
        cell = page.locator("#tables > div").nth(i).locator("table").bounding_box()
        assert cell["x"] >= tables[i]["x"] - 1
    page.wait_for_function("document.querySelector('#hist').chart?.series.length === 4")
    hist = chart(page, "#hist")
    assert hist["series"] == ["stored", "re-run paper", "re-run default"]
    api = server.client.get(
        f"/api/surveys/{server.survey_id}/dashboard", params={"compare": "paper,default"}
    ).json()
    assert [s["values"] for s in hist["summary"]["series"]] == [
        api["histogram"]["counts"]["all"],
        api["runs"]["paper"]["histogram"]["counts"]["all"],
        api["runs"]["default"]["histogram"]["counts"]["all"],
    ]


def test_charts_have_even_distinct_ticks_and_nothing_drawn_over_anything(page: Any, server: Server) -> None:
    page.goto(f"/surveys/{server.survey_id}/dashboard")
    page.wait_for_function("['#hist', '#scatter', '#errors'].every(s => document.querySelector(s).chart)")
    for sel in CHARTS:
        c = chart(page, sel)
        ticks = c["ySplits"]
        steps = [round(b - a, 9) for a, b in zip(ticks, ticks[1:], strict=False)]
        assert len(ticks) >= 3 and len(set(steps)) == 1 and steps[0] > 0, (sel, ticks)
        assert len(set(c["yValues"])) == len(c["yValues"]), (sel, c["yValues"])  # no "0, 1, 1, 2, 2"
        if sel != "#scatter":  # counts: whole numbers only
            assert all(float(v) == int(float(v)) for v in c["yValues"]), (sel, c["yValues"])
        # The legend sits below the plot, not over the bars; the chart stays inside its card.
        assert c["legend"]["y"] >= c["plot"]["y"] + c["plot"]["height"] - 1, (sel, c)
        assert c["root"]["x"] + c["root"]["width"] <= c["node"]["x"] + c["node"]["width"] + 1, (sel, c)
        if sel != "#errors":  # numeric x axes: even, distinct ticks too
            xt = c["xSplits"]
            xsteps = {round(b - a, 9) for a, b in zip(xt, xt[1:], strict=False)}
            assert len(xt) >= 3 and len(xsteps) == 1, (sel, xt)
            assert len(set(c["xValues"])) == len(c["xValues"]), (sel, c["xValues"])
    # One tick per class on the per-class chart, named as the table names them.
    errors = chart(page, "#errors")
    assert errors["xValues"] == errors["summary"]["labels"]
