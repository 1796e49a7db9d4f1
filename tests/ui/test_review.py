"""The review page in a real Chromium against the real server: every edit checked in the database."""

from __future__ import annotations

from typing import Any

import pytest

from tests.ui.helpers import R, db_boxes, drag, open_review, point, selected, settle, xyxy
from tests.ui.server import Server

pytestmark = pytest.mark.browser


def pair_ids(server: Server, **filters: str) -> list[int]:
    res = server.client.get(
        f"/api/surveys/{server.survey_id}/pairs", params={"limit": 1000, **filters}
    ).json()
    return [p["id"] for p in res["data"]]


_FRESH: dict[str, list[int]] = {}


def fresh_pair(server: Server, k: int) -> int:
    """The k-th pair that had no manual sonar boxes when the session started (tests own one each)."""
    if server.url not in _FRESH:
        _FRESH[server.url] = pair_ids(server, has_manual="false")
    ids = _FRESH[server.url]
    assert len(ids) > k, f"the simulated survey needs more pairs without manual boxes ({ids})"
    return ids[k]


def near(a: tuple[float, ...], b: tuple[float, ...], tol: float = 1.0) -> bool:
    return all(abs(p - q) <= tol for p, q in zip(a, b, strict=True))


def only_manual(server: Server, pair_id: int) -> dict[str, Any]:
    boxes = db_boxes(server, pair_id)
    assert len(boxes) == 1, boxes
    return boxes[0]


def open_polar(page: Any, pair_id: int) -> None:
    """The review page of a pair in the polar view, nothing selected."""
    open_review(page, pair_id)
    page.keyboard.press("Escape")
    if page.evaluate("window.knotsReview.state.view") != "polar":
        page.keyboard.press("v")


def test_draw_nudge_resize_undo_redo_in_polar_view(page: Any, server: Server) -> None:
    pid = fresh_pair(server, 0)
    open_polar(page, pid)
    drag(page, "sonar", (100, 200), (140, 260))
    settle(page)
    drawn = only_manual(server, pid)
    assert near(xyxy(drawn), (100, 200, 140, 260)), drawn

    page.keyboard.press("ArrowRight")
    page.keyboard.press("Shift+ArrowDown")
    settle(page)
    x0, y0, x1, y1 = xyxy(drawn)
    assert xyxy(only_manual(server, pid)) == (x0 + 1, y0 + 10, x1 + 1, y1 + 10)

    nudged = xyxy(only_manual(server, pid))
    drag(
        page, "sonar", (nudged[2], (nudged[1] + nudged[3]) / 2), (nudged[2] + 15, (nudged[1] + nudged[3]) / 2)
    )
    settle(page)
    resized = xyxy(only_manual(server, pid))
    assert resized[:2] == nudged[:2] and resized[3] == nudged[3]
    assert near((resized[2],), (nudged[2] + 15,)), resized

    page.keyboard.press("Control+z")
    settle(page)
    assert xyxy(only_manual(server, pid)) == nudged
    page.keyboard.press("Control+z")  # the run of nudges is one step
    settle(page)
    assert xyxy(only_manual(server, pid)) == xyxy(drawn)
    page.keyboard.press("Control+Shift+z")
    settle(page)
    assert xyxy(only_manual(server, pid)) == nudged
    page.keyboard.press("Control+y")
    settle(page)
    assert xyxy(only_manual(server, pid)) == resized
    # Undoing the drawing itself deletes the box; redo brings it back.
    for _ in range(3):
        page.keyboard.press("Control+z")
    settle(page)
    assert db_boxes(server, pid) == []
    page.keyboard.press("Control+Shift+z")
    settle(page)
    assert near(xyxy(only_manual(server, pid)), xyxy(drawn), 0)


def test_shift_drag_draws_inside_an_existing_box(page: Any, server: Server) -> None:
    pid = fresh_pair(server, 10)
    open_polar(page, pid)
    drag(page, "sonar", (100, 200), (160, 300))
    settle(page)
    outer = only_manual(server, pid)
    # A plain drag inside the box moves it; with Shift held it draws a second, smaller box.
    drag(page, "sonar", (115, 220), (140, 260), hold="Shift")
    settle(page)
    boxes = sorted(db_boxes(server, pid), key=lambda b: b["id"])
    assert len(boxes) == 2, boxes
    assert xyxy(boxes[0]) == xyxy(outer)
    assert near(xyxy(boxes[1]), (115, 220, 140, 260)), boxes[1]


def test_edge_nudging_by_key_and_by_click(page: Any, server: Server) -> None:
    pid = fresh_pair(server, 1)
    open_review(page, pid)
    drag(page, "sonar", (60, 300), (90, 340))
    settle(page)
    box = xyxy(only_manual(server, pid))
    page.keyboard.press("e")  # left edge
    assert page.evaluate(f"{R}.edge()") == "x0"
    for _ in range(3):
        page.keyboard.press("ArrowLeft")
    page.keyboard.press("ArrowUp")  # does not move a left edge
    settle(page)
    assert xyxy(only_manual(server, pid)) == (box[0] - 3, box[1], box[2], box[3])
    page.keyboard.press("e")  # top edge
    page.keyboard.press("Shift+ArrowDown")
    settle(page)
    assert xyxy(only_manual(server, pid)) == (box[0] - 3, box[1] + 10, box[2], box[3])
    # Ctrl+arrows resize from the right and bottom edges.
    page.keyboard.press("Escape")
    page.keyboard.press("Control+ArrowRight")
    page.keyboard.press("Control+ArrowDown")
    settle(page)
    assert xyxy(only_manual(server, pid)) == (box[0] - 3, box[1] + 10, box[2] + 1, box[3] + 1)
    # A click near the bottom edge picks it; the arrows then move that edge only.
    cur = xyxy(only_manual(server, pid))
    x, y = point(page, "sonar", (cur[0] + cur[2]) / 2, cur[3])
    page.mouse.click(x, y + 2)
    assert page.evaluate(f"{R}.edge()") == "y1"
    page.keyboard.press("ArrowDown")
    settle(page)
    assert xyxy(only_manual(server, pid)) == (cur[0], cur[1], cur[2], cur[3] + 1)
    # An edge never crosses its opposite edge.
    page.keyboard.press("e")
    page.keyboard.press("e")  # left edge again after cycling past the bottom
    assert page.evaluate(f"{R}.edge()") == "x0"
    for _ in range(8):
        page.keyboard.press("Shift+ArrowRight")
    settle(page)
    final = xyxy(only_manual(server, pid))
    assert final[2] - final[0] >= 1
    # Tab cycles through the boxes of the pair.
    page.keyboard.press("Escape")
    page.keyboard.press("Escape")
    assert selected(page) is None
    page.keyboard.press("Tab")
    assert selected(page) is not None


def test_accept_auto_box_and_class_by_number(page: Any, server: Server) -> None:
    owned = {fresh_pair(server, k) for k in range(4)}
    pid = next(p for p in pair_ids(server, has_auto="true", has_manual="false") if p not in owned)
    auto = db_boxes(server, pid, "auto")
    assert auto
    open_review(page, pid)
    page.keyboard.press("a")
    settle(page)
    manual = db_boxes(server, pid)
    assert len(manual) == 1
    assert any(xyxy(manual[0]) == xyxy(a) and manual[0]["cls"] == a["cls"] for a in auto)
    assert "1.00" in page.inner_text("#box-rows")  # the matched pair's IOU
    page.keyboard.press("1")  # class 1 of the survey
    settle(page)
    classes = server.client.get(f"/api/surveys/{server.survey_id}").json()["classes"]
    assert db_boxes(server, pid)[0]["cls"] == classes[0]
    page.keyboard.press("Delete")
    settle(page)
    assert db_boxes(server, pid) == []
    assert len(db_boxes(server, pid, "auto")) == len(auto)  # the automatic result is kept


def test_fan_view_edits_are_stored_in_polar(page: Any, server: Server) -> None:
    pid = fresh_pair(server, 2)
    open_review(page, pid)
    if page.evaluate("window.knotsReview.state.view") != "fan":
        page.keyboard.press("v")
    assert page.evaluate("window.knotsReview.state.view") == "fan"
    page.wait_for_function("window.knotsReview.state.detail && document.body.dataset.ready === '1'")
    # Opposite corners of an annular sector: bearing from column 80 to 120, range from row 250 to 330.
    drag(page, "sonar", (80, 250), (120, 330))
    settle(page)
    box = xyxy(only_manual(server, pid))
    assert near(box, (80, 250, 120, 330)), box
    # Drag the far arc outwards.
    drag(page, "sonar", ((box[0] + box[2]) / 2, box[3]), ((box[0] + box[2]) / 2, box[3] + 30))
    settle(page)
    moved = xyxy(only_manual(server, pid))
    assert moved[:3] == box[:3] and near((moved[3],), (box[3] + 30,)), moved
    assert page.evaluate(f"{R}.edge()") == "y1"
    page.keyboard.press("ArrowUp")  # up is farther in the fan view: +1 row
    settle(page)
    assert xyxy(only_manual(server, pid)) == (*moved[:3], moved[3] + 1)
    page.keyboard.press("Escape")
    page.keyboard.press("ArrowLeft")  # whole box one beam to port
    settle(page)
    after = xyxy(only_manual(server, pid))
    assert after == (moved[0] - 1, moved[1], moved[2] - 1, moved[3] + 1)
    # The polar view shows the same stored box.
    page.keyboard.press("v")
    assert page.evaluate("window.knotsReview.state.view") == "polar"
    sel = selected(page)
    assert sel is not None and xyxy(sel) == after
    page.keyboard.press("v")  # leave the fan view on for the other tests' screenshots


def test_conflict_shows_both_versions_and_loses_nothing(page: Any, server: Server) -> None:
    pid = fresh_pair(server, 3)
    page.expected_statuses.add(409)  # the browser logs the refused save; the page handles it
    open_review(page, pid)
    drag(page, "sonar", (30, 100), (60, 150))
    settle(page)
    box = only_manual(server, pid)
    # Someone else moves the box.
    theirs = server.client.patch(
        f"/api/boxes/{box['id']}", json={"version": box["version"], "x0": box["x0"] - 5}
    ).json()
    page.keyboard.press("ArrowRight")
    dialog = page.locator("#conflict-dialog")
    dialog.wait_for(state="visible")
    assert f"x {theirs['x0']:.0f}" in page.inner_text("#conflict-theirs")
    assert f"x {box['x0'] + 1:.0f}" in page.inner_text("#conflict-mine")
    page.get_by_role("button", name="Take the server's").click()
    settle(page)
    assert xyxy(selected(page)) == xyxy(theirs)
    assert xyxy(only_manual(server, pid)) == xyxy(theirs)
    # Again, keeping the reviewer's version this time.
    current = only_manual(server, pid)
    server.client.patch(
        f"/api/boxes/{current['id']}", json={"version": current["version"], "y1": current["y1"] + 7}
    )
    page.keyboard.press("ArrowDown")
    dialog.wait_for(state="visible")
    page.get_by_role("button", name="Keep mine").click()
    settle(page)
    mine = xyxy(selected(page))
    assert mine == (theirs["x0"], theirs["y0"] + 1, theirs["x1"], theirs["y1"] + 1)
    assert xyxy(only_manual(server, pid)) == mine


def test_review_status_next_pair_and_kept_zoom(page: Any, server: Server) -> None:
    ids = pair_ids(server)
    pid = ids[5]
    open_review(page, pid)
    canvas = page.locator("#sonar-canvas").bounding_box()
    page.mouse.move(canvas["x"] + canvas["width"] / 2, canvas["y"] + canvas["height"] / 2)
    page.mouse.wheel(0, -600)
    scale = page.evaluate("window.knotsReview.state.views['sonar-' + window.knotsReview.state.view].scale")
    assert scale > 1.5
    page.keyboard.press("Enter")  # reviewed, then the next pair
    page.wait_for_function(f"document.body.dataset.pairId === '{ids[6]}'")
    detail = server.client.get(f"/api/pairs/{pid}").json()
    assert detail["review"]["status"] == "reviewed"
    kept = page.evaluate("window.knotsReview.state.views['sonar-' + window.knotsReview.state.view].scale")
    assert abs(kept - scale) < 1e-6
    page.keyboard.press("p")
    page.wait_for_function(f"document.body.dataset.pairId === '{pid}'")
    assert "reviewed" in page.inner_text("#review-status")
    page.keyboard.press("o")  # no object
    page.wait_for_function(f"document.body.dataset.pairId === '{ids[6]}'")
    assert server.client.get(f"/api/pairs/{pid}").json()["review"]["no_object"] is True
    page.keyboard.press("?")
    assert page.locator("#help-dialog").is_visible()
    page.keyboard.press("Escape")
    # The stage switch shows each preprocessing stage under the boxes.
    for stage in ("raw", "brightened", "diffused", "binarised", "closed"):
        with page.expect_response(lambda r, s=stage: f"/image/stage/{s}" in r.url) as response:
            page.keyboard.press("g")
        assert response.value.ok and response.value.headers["content-type"].startswith("image/")
        assert page.evaluate("window.knotsReview.state.stage") == stage
    page.keyboard.press("g")
    assert page.evaluate("window.knotsReview.state.stage") == "image"


def test_keyboard_only_box_and_class(page: Any, server: Server) -> None:
    pid = pair_ids(server)[0]
    open_review(page, pid)
    before = len(db_boxes(server, pid))
    page.keyboard.press("3")  # class 3 for the next box
    page.keyboard.press("c")  # a box in the middle of the view
    page.keyboard.press("Shift+ArrowLeft")
    page.keyboard.press("Control+ArrowDown")
    settle(page)
    boxes = db_boxes(server, pid)
    assert len(boxes) == before + 1
    classes = server.client.get(f"/api/surveys/{server.survey_id}").json()["classes"]
    new = [b for b in boxes if b["id"] == selected(page)["id"]][0]
    assert new["cls"] == classes[2]
    x0, y0, x1, y1 = xyxy(new)
    assert x1 - x0 >= 1 and y1 - y0 >= 2
    # On a toolbar button Enter presses that button only (it does not also mark the pair reviewed),
    # and Tab moves the focus on instead of walking the boxes.
    status = server.client.get(f"/api/pairs/{pid}").json()["review"]["status"]
    page.locator("#next-btn").focus()
    page.keyboard.press("Tab")
    assert page.evaluate("document.activeElement.id") == "reviewed-btn"
    page.locator("#next-btn").focus()
    page.keyboard.press("Enter")
    nxt = pair_ids(server)[1]
    page.wait_for_function(f"document.body.dataset.pairId === '{nxt}'")
    assert server.client.get(f"/api/pairs/{pid}").json()["review"]["status"] == status


def test_optical_box_edit_reruns_the_transfer(page: Any, server: Server) -> None:
    pid = pair_ids(server)[7]
    open_review(page, pid)
    page.locator("#optical-canvas").focus()
    w, h = page.evaluate(
        "[window.knotsReview.state.detail.optical.width, window.knotsReview.state.detail.optical.height]"
    )
    drag(page, "optical", (w * 0.4, h * 0.3), (w * 0.6, h * 0.7))
    settle(page)
    page.wait_for_function("window.knotsReview.state.detail._rev >= 1", timeout=15000)
    optical = db_boxes(server, pid, "manual", "optical")
    assert len(optical) == 1
    page_auto = page.evaluate(
        f"{R}.boxes().filter(b => b.source === 'auto').map(b => b.id).sort((a, b) => a - b)"
    )
    assert page_auto == sorted(b["id"] for b in db_boxes(server, pid, "auto"))
    bands = page.evaluate("window.knotsReview.state.detail.azimuth_bands.map(b => b.optical_box_id)")
    assert optical[0]["id"] in bands
    band = page.evaluate(
        f"window.knotsReview.state.detail.azimuth_bands.find(b => b.optical_box_id === {optical[0]['id']})"
    )

    def page_matches_db() -> None:
        ids = page.evaluate(
            f"{R}.boxes().filter(b => b.source === 'auto').map(b => b.id).sort((a, b) => a - b)"
        )
        assert ids == sorted(b["id"] for b in db_boxes(server, pid, "auto"))

    # Moving the optical box to the right moves its azimuth band to starboard.
    rev = page.evaluate("window.knotsReview.state.detail._rev")
    page.keyboard.press("Shift+ArrowRight")
    page.keyboard.press("Shift+ArrowRight")
    settle(page)
    page.wait_for_function(f"window.knotsReview.state.detail._rev > {rev}", timeout=15000)
    moved = page.evaluate(
        f"window.knotsReview.state.detail.azimuth_bands.find(b => b.optical_box_id === {optical[0]['id']})"
    )
    assert moved["bearing_deg0"] > band["bearing_deg0"]
    page_matches_db()
    # Deleting it removes its band.
    rev = page.evaluate("window.knotsReview.state.detail._rev")
    page.keyboard.press("Delete")
    settle(page)
    page.wait_for_function(f"window.knotsReview.state.detail._rev > {rev}", timeout=15000)
    assert db_boxes(server, pid, "manual", "optical") == []
    bands = page.evaluate("window.knotsReview.state.detail.azimuth_bands.map(b => b.optical_box_id)")
    assert optical[0]["id"] not in bands
    page_matches_db()


def test_a_viewer_can_look_but_not_edit(browser: Any, server: Server) -> None:
    from tests.support.accounts import make_user

    make_user(server.db_url, "viewer-one", "viewer", "viewer password 1")
    context = browser.new_context(viewport={"width": 1366, "height": 768}, base_url=server.url)
    assert context.request.post(
        "/api/auth/login", data={"name": "viewer-one", "password": "viewer password 1"}
    ).ok
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    pid = pair_ids(server)[6]
    before = db_boxes(server, pid)
    open_review(page, pid)
    drag(page, "sonar", (50, 100), (80, 150))
    assert "viewer" in page.inner_text("#status-line")
    assert page.evaluate(f"{R}.pending()") == 0
    assert db_boxes(server, pid) == before
    context.close()
    assert not errors


def test_held_arrow_key_saves_every_nudge_without_flooding(page: Any, server: Server) -> None:
    pid = pair_ids(server)[6]
    known = {b["id"] for b in db_boxes(server, pid)}
    open_review(page, pid)
    drag(page, "sonar", (20, 400), (50, 440))
    settle(page)
    (box,) = [b for b in db_boxes(server, pid) if b["id"] not in known]

    def current() -> tuple[float, float, float, float]:
        return xyxy(next(b for b in db_boxes(server, pid) if b["id"] == box["id"]))

    patches: list[str] = []
    page.on("request", lambda r: patches.append(r.url) if r.method == "PATCH" else None)
    for _ in range(40):  # like a held key: no waiting between presses
        page.keyboard.press("ArrowRight")
    settle(page)
    assert current() == (box["x0"] + 40, box["y0"], box["x1"] + 40, box["y1"])
    assert 1 <= len(patches) <= 40
    page.keyboard.press("Control+z")  # the whole run is one step
    settle(page)
    assert current() == xyxy(box)


def test_going_back_shows_the_edits_made_before_leaving(page: Any, server: Server) -> None:
    pid = fresh_pair(server, 4)
    open_review(page, pid)
    # Shift: (150, 150) lies a pixel from an automatic box's corner; this test draws a new box.
    drag(page, "sonar", (150, 150), (180, 200), hold="Shift")
    drawn = selected(page)
    for _ in range(5):
        page.keyboard.press("ArrowDown")
    page.keyboard.press("Enter")  # reviewed and on, while the nudges may still be saving
    page.wait_for_function(f"document.body.dataset.pairId !== '{pid}'")
    page.keyboard.press("p")
    page.wait_for_function(f"document.body.dataset.pairId === '{pid}'")
    settle(page)
    shown = page.evaluate(f"{R}.boxes().filter(b => b.source === 'manual' && b.modality === 'sonar')")
    assert [xyxy(b) for b in shown] == [xyxy(b) for b in db_boxes(server, pid)]
    assert xyxy(only_manual(server, pid))[1] == drawn["y0"] + 5


def test_toolbar_is_one_row_on_a_laptop_screen(page: Any, server: Server) -> None:
    # 1366 x 768 (the page fixture's viewport): a second toolbar row would take height from the images.
    open_review(page, pair_ids(server)[-1])  # only looked at
    bar = page.locator(".review-toolbar").bounding_box()
    button = page.locator("#prev-btn").bounding_box()
    assert bar["height"] < 1.6 * button["height"], (bar, button)
    assert page.locator("#help-btn").bounding_box()["x"] + 20 < bar["x"] + bar["width"] + 1


def test_history_restores_a_box_in_place_without_reloading(page: Any, server: Server) -> None:
    pid = fresh_pair(server, 5)
    open_review(page, pid)
    page.keyboard.press("c")  # a box in the middle of the view
    settle(page)
    drawn = only_manual(server, pid)
    for _ in range(3):
        page.keyboard.press("ArrowRight")
    settle(page)
    assert xyxy(only_manual(server, pid))[0] == drawn["x0"] + 3
    page.evaluate("window.notReloaded = true")
    page.locator("#history-panel summary").click()
    entries = page.locator("#history-list li")
    entries.filter(has_text="create").first.get_by_role("button").click()
    page.wait_for_function(
        f"{R}.boxes().some(b => b.id === {drawn['id']} && b.x0 === {drawn['x0']})", timeout=10000
    )
    assert page.evaluate("window.notReloaded") is True
    restored = only_manual(server, pid)
    assert xyxy(restored) == xyxy(drawn) and restored["version"] > drawn["version"]
    # The restored box is selected and editable at once: its next nudge is saved on top.
    assert selected(page)["id"] == drawn["id"]
    page.keyboard.press("ArrowDown")
    settle(page)
    assert xyxy(only_manual(server, pid)) == (drawn["x0"], drawn["y0"] + 1, drawn["x1"], drawn["y1"] + 1)
    # The list is read again: the newest entry (the restore) offers no button.
    entries.filter(has_text="restore").first.wait_for()
