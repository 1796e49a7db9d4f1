"""The review page's display: the image under the boxes is the one the controls name (issue 15
bug 1), the help overlay fits a laptop (bug 4), and a first view that needs no fiddling (item 6)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from tests.ui.helpers import R, open_review
from tests.ui.server import Server

pytestmark = pytest.mark.browser

# Records the source of every image drawn on the sonar canvas (an <img> or a recoloured canvas
# that carries its image's URL), so a test sees what the reviewer sees under the boxes.
SPY = """(() => {
  const draw = CanvasRenderingContext2D.prototype.drawImage;
  CanvasRenderingContext2D.prototype.drawImage = function (img, ...rest) {
    if (this.canvas && this.canvas.id === 'sonar-canvas') {
      const src = (img.dataset && img.dataset.src) || img.src || '';
      window.sonarDrawn = src.replace(location.origin, '');
    }
    return draw.call(this, img, ...rest);
  };
  const text = CanvasRenderingContext2D.prototype.fillText;
  CanvasRenderingContext2D.prototype.fillText = function (t, x, y, ...rest) {
    if (this.canvas && this.canvas.id === 'sonar-canvas') (window.sonarTexts ||= []).push([t, x, y]);
    return text.call(this, t, x, y, ...rest);
  };
})();"""


def pair_ids(server: Server, **filters: str) -> list[int]:
    res = server.client.get(
        f"/api/surveys/{server.survey_id}/pairs", params={"limit": 1000, **filters}
    ).json()
    return [p["id"] for p in res["data"]]


def drawn(page: Any) -> str:
    return str(page.evaluate("window.sonarDrawn || ''"))


def wait_until_held(page: Any, held: list[Any], failure: str) -> None:
    """Wait until a route has held a request: its handler runs only while Playwright waits."""
    for _ in range(200):
        if held:
            return
        page.wait_for_timeout(50)
    raise AssertionError(failure)


def test_a_late_stage_image_is_not_drawn_over_the_stage_asked_for(page: Any, server: Server) -> None:
    page.add_init_script(SPY)
    pid = pair_ids(server)[2]
    open_review(page, pid)
    assert page.evaluate("window.knotsReview.state.stage") == "image"
    held: list[Any] = []
    page.route("**/image/stage/raw*", held.append)  # the raw stage answers last
    page.keyboard.press("g")  # raw
    page.keyboard.press("g")  # brightened, answered at once
    page.wait_for_function("(window.sonarDrawn || '').includes('/image/stage/brightened')")
    wait_until_held(page, held, "pressing g did not ask for the raw stage")
    with page.expect_response("**/image/stage/raw*"):
        for route in held:
            route.continue_()
    page.wait_for_timeout(300)  # the late answer has been handled
    assert page.locator("#stage-select").input_value() == "brightened"
    assert "/image/stage/brightened" in drawn(page), drawn(page)


def test_a_late_fan_image_is_not_drawn_under_polar_boxes(page: Any, server: Server) -> None:
    page.add_init_script(SPY)
    pid = pair_ids(server)[3]
    open_review(page, pid)
    if page.evaluate("window.knotsReview.state.view") != "polar":
        page.keyboard.press("v")
        page.wait_for_function("(window.sonarDrawn || '').includes('view=polar')")
    sonar = page.evaluate("window.knotsReview.state.detail.sonar")
    held: list[Any] = []
    page.route("**/image/sonar?view=fan*", held.append)
    page.keyboard.press("v")  # fan, held
    page.keyboard.press("v")  # polar again (already loaded)
    wait_until_held(page, held, "pressing v did not ask for the fan image")
    with page.expect_response("**/image/sonar?view=fan*"):
        for route in held:
            route.continue_()
    page.wait_for_timeout(300)
    assert page.evaluate("window.knotsReview.state.view") == "polar"
    assert page.locator("#view-polar").is_checked()
    assert drawn(page).endswith(sonar["url_polar"].replace("http://testserver", "")), (drawn(page), sonar)


def test_help_overlay_fits_a_laptop_screen(page: Any, server: Server, tmp_path: Path) -> None:
    open_review(page, pair_ids(server)[0])  # the page fixture is 1366 x 768
    page.keyboard.press("?")
    dialog = page.locator("#help-dialog")
    dialog.wait_for(state="visible")
    page.screenshot(path=str(tmp_path / "help-1366x768.png"))
    box = dialog.bounding_box()
    title = page.locator("#help-title").bounding_box()
    assert box["y"] >= 0 and box["y"] + box["height"] <= 768, box
    assert title["y"] >= box["y"] and title["y"] + title["height"] <= 768, (title, box)
    assert page.evaluate("document.querySelector('#help-dialog').scrollTop") == 0
    help_js = "document.getElementById('help-dialog')"
    fits = page.evaluate(f"(d => d.scrollHeight <= d.clientHeight + 1)({help_js})")
    assert fits, "the help overlay needs scrolling at 1366 x 768"
    columns = page.locator("#help-dialog dl")
    assert columns.count() == 2
    widths = [columns.nth(i).bounding_box()["width"] for i in range(2)]
    assert min(widths) >= 0.4 * box["width"], widths
    descriptions = page.locator("#help-dialog dd")
    narrowest = min(descriptions.nth(i).bounding_box()["width"] for i in range(descriptions.count()))
    assert narrowest >= 200, f"a description column is {narrowest:.0f} px wide"
    # The overlay lists the keys the page answers to, written from the same table.
    text = dialog.inner_text()
    for key in ("PageDown", "Shift+A", "Ctrl + arrows", "g / Shift+G", "[ ]", "?"):
        assert key in text, key


# ---- a first view that needs no fiddling (issue 15 item 6) -------------------------------------

FRAME_STATS = """() => {
  const c = window.knotsReview.api.sonarFrame();
  const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  const lum = new Uint32Array(256); let r = 0, g = 0, b = 0, near = 0, far = 0;
  const half = c.height / 2;
  for (let i = 0, p = 0; i < d.length; i += 4, p++) {
    const l = Math.round(0.299 * d[i] + 0.587 * d[i + 1] + 0.114 * d[i + 2]);
    lum[l]++; r += d[i]; g += d[i + 1]; b += d[i + 2];
    if (Math.floor(p / c.width) < half) near += l; else far += l;
  }
  const n = d.length / 4; let acc = 0, p1 = -1, p99 = 0;
  for (let v = 0; v < 256; v++) {
    acc += lum[v];
    if (p1 < 0 && acc >= 0.01 * n) p1 = v;
    if (acc >= 0.99 * n) { p99 = v; break; }
  }
  return { p1, p99, r: r / n, g: g / n, b: b / n, farOverNear: far / Math.max(1, near) };
}"""


def sonar_boxes_on_screen(page: Any) -> list[list[float]]:
    """Screen rectangles (relative to the sonar canvas) of the sonar boxes and azimuth bands."""
    return page.evaluate(
        """() => { const k = window.knotsReview, api = k.api, d = k.state.detail;
        const r = document.getElementById('sonar-canvas').getBoundingClientRect();
        const boxes = api.boxes().filter(b => b.modality === 'sonar');
        const ys = boxes.length ? [Math.min(...boxes.map(b => b.y0)), Math.max(...boxes.map(b => b.y1))]
          : [0, d.sonar.height];
        const bands = (d.azimuth_bands || []).map(b => ({x0: b.col0, x1: b.col1, y0: ys[0], y1: ys[1]}));
        return [...boxes, ...bands].map(b => {
          const p = api.pagePoint('sonar', b.x0, b.y0), q = api.pagePoint('sonar', b.x1, b.y1);
          return [p[0] - r.left, p[1] - r.top, q[0] - r.left, q[1] - r.top]; }); }"""
    )


def test_first_view_frames_boxes_and_bands_and_the_polar_frame_fills_the_width(
    page: Any, server: Server
) -> None:
    pid = pair_ids(server, has_auto="true")[0]
    open_review(page, pid, fit=False)
    assert page.evaluate("window.knotsReview.state.view") == "polar"
    view = page.evaluate(f"{R}.sonarView()")
    rects = sonar_boxes_on_screen(page)
    assert rects
    left, top = min(r[0] for r in rects), min(r[1] for r in rects)
    right, bottom = max(r[2] for r in rects), max(r[3] for r in rects)
    # Everything the method found or looked at is in view, with a margin...
    assert left >= 0 and top >= 0 and right <= view["viewW"] and bottom <= view["viewH"], (rects, view)
    # ...and it fills the pane (zoomed in as far as the margin allows, unless the whole frame fits).
    fills = max((right - left) / view["viewW"], (bottom - top) / view["viewH"])
    page.keyboard.press("0")
    fit = page.evaluate(f"{R}.sonarView()")
    assert fills >= 0.6 or abs(view["scale"] - fit["scale"]) < 1e-9, (fills, view, fit)
    # Fitted, the 512-beam polar frame is stretched across the pane's width, not a third of it.
    drawn_width = fit["contentW"] * fit["scale"] * fit["aspect"]
    assert drawn_width >= 0.95 * fit["viewW"], fit
    assert fit["contentH"] * fit["scale"] >= 0.95 * fit["viewH"], fit


def test_zoom_carries_over_only_while_walking_the_set(page: Any, server: Server) -> None:
    ids = pair_ids(server)
    open_review(page, ids[8], fit=False)
    framed = page.evaluate("window.knotsReview.state.views['sonar-polar']")
    open_review(page, ids[7], fit=False)
    canvas = page.locator("#sonar-canvas").bounding_box()
    page.mouse.move(canvas["x"] + canvas["width"] / 2, canvas["y"] + canvas["height"] / 2)
    page.mouse.wheel(0, -600)
    zoomed = page.evaluate("window.knotsReview.state.views['sonar-polar']")
    page.keyboard.press("n")  # walking the set: the zoom goes along
    page.wait_for_function(f"document.body.dataset.pairId === '{ids[8]}'")
    assert page.evaluate("window.knotsReview.state.views['sonar-polar'].scale") == pytest.approx(
        zoomed["scale"]
    )
    page.goto(f"/surveys/{server.survey_id}")  # opened from the grid: a fresh first view
    page.locator(f"#pair-grid a[href*='/pairs/{ids[8]}']").first.click()
    page.wait_for_function("window.knotsReview && window.knotsReview.ready", timeout=15000)
    again = page.evaluate("window.knotsReview.state.views['sonar-polar']")
    assert again["scale"] == pytest.approx(framed["scale"]) and again["scale"] != pytest.approx(
        zoomed["scale"]
    )


def test_automatic_contrast_colour_map_and_range_gain(page: Any, server: Server) -> None:
    pid = pair_ids(server)[4]
    open_review(page, pid)
    page.wait_for_function(f"{R}.sonarFrame() && {R}.sonarFrame().dataset")
    auto = page.evaluate(FRAME_STATS)
    assert page.locator("#auto-contrast").is_checked()  # on by default
    page.keyboard.press("k")  # automatic contrast off: the frame as sent, at gain 1
    page.wait_for_function("!window.knotsReview.state.settings.autoContrast")
    plain = page.evaluate(FRAME_STATS)
    # The percentile window stretches the frame over more of the grey scale, whatever level it was sent at.
    assert auto["p99"] - auto["p1"] >= 1.4 * (plain["p99"] - plain["p1"]), (auto, plain)
    assert auto["p99"] >= 120 and auto["p1"] <= plain["p1"], (auto, plain)
    page.keyboard.press("k")
    # The amber map: warm colours, not grey.
    page.locator(".display-menu summary").click()
    page.locator("#colour-map").select_option("amber")
    amber = page.evaluate(FRAME_STATS)
    assert amber["r"] > 1.5 * amber["b"] + 1, amber
    page.locator("#colour-map").select_option("grey")
    grey = page.evaluate(FRAME_STATS)
    assert abs(grey["r"] - grey["b"]) < 1, grey
    # Range-compensated gain lifts the far half of the polar frame against the near half.
    page.locator("#range-gain").check()
    lifted = page.evaluate(FRAME_STATS)
    assert lifted["farOverNear"] > grey["farOverNear"] * 1.1, (lifted, grey)
    # The settings are kept for the next visit.
    open_review(page, pid)
    assert page.locator("#range-gain").is_checked()
    assert page.evaluate("window.knotsReview.state.settings.colourMap") == "grey"


def test_labels_of_boxes_out_of_view_are_not_drawn(page: Any, server: Server) -> None:
    page.add_init_script(SPY)
    pid = max(
        pair_ids(server, has_auto="true"),
        key=lambda p: len(
            [b for b in server.client.get(f"/api/pairs/{p}").json()["boxes"] if b["modality"] == "sonar"]
        ),
    )
    open_review(page, pid)
    page.keyboard.press("Tab")  # the first sonar box
    page.keyboard.press("f")
    for _ in range(12):
        page.keyboard.press("+")
    # One synchronous step: the labels drawn and the boxes in view are read at the same transform
    # (a zoom step still being applied between two reads would count another view's labels).
    texts, in_view, n_boxes = page.evaluate(
        """() => { const api = window.knotsReview.api, c = document.getElementById('sonar-canvas');
        window.sonarTexts = [];
        window.knotsReview.api.redraw();
        const r = c.getBoundingClientRect();
        const sonar = api.boxes().filter(b => b.modality === 'sonar');
        const inView = sonar.filter(b => {
          const p = api.pagePoint('sonar', b.x0, b.y0), q = api.pagePoint('sonar', b.x1, b.y1);
          return q[0] >= r.left && p[0] <= r.right && q[1] >= r.top && p[1] <= r.bottom; }).length;
        return [window.sonarTexts, inView, sonar.length]; }"""
    )
    assert in_view < n_boxes, "the zoom should leave some boxes out of view"
    assert len(texts) == in_view, (texts, in_view, n_boxes)


def test_box_list_uses_the_side_panel_height(page: Any, server: Server) -> None:
    open_review(page, pair_ids(server)[0])
    side = page.locator("aside.side").bounding_box()
    rows = page.locator(".side .table-scroll").bounding_box()
    assert rows["height"] >= 0.35 * side["height"], (rows, side)
    assert rows["y"] + rows["height"] <= side["y"] + side["height"] + 1
