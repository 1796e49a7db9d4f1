"""A corrected box proposed in the next pairs, in a real Chromium: t proposes, y and Shift+Y accept."""

from __future__ import annotations

from typing import Any

import pytest

from tests.ui.helpers import R, db_boxes, drag, open_review, settle, xyxy
from tests.ui.server import Server

pytestmark = pytest.mark.browser
CYAN = (0, 229, 255)  # PROPOSAL_COLOUR in review-propagate.js


def corrected_pair(server: Server) -> tuple[list[int], dict[str, Any]]:
    """The pairs in order and an automatic sonar box, on a pair followed by at least three more."""
    ids = [p["id"] for p in server.client.get(
        f"/api/surveys/{server.survey_id}/pairs", params={"limit": 1000}).json()["data"]]
    for k in range(len(ids) - 4, -1, -1):
        autos = db_boxes(server, ids[k], source="auto")
        big = [b for b in autos if b["x1"] - b["x0"] >= 6 and b["y1"] - b["y0"] >= 6]
        if big:
            return ids[k:], big[0]
    pytest.fail("the simulated survey has no automatic sonar box to correct")


def shows_colour(page: Any, box: dict[str, Any], colour: tuple[int, int, int]) -> bool:
    """Whether the sonar canvas has `colour` on the box's outline (dashed, so a few points are read)."""
    return bool(page.evaluate(
        """([b, c]) => {
          const canvas = document.querySelector('#sonar-canvas');
          const r = canvas.getBoundingClientRect(), dpr = canvas.width / r.width;
          const ctx = canvas.getContext('2d');
          for (let i = 0; i <= 20; i++) {
            const x = b.x0 + (b.x1 - b.x0) * i / 20;
            for (const y of [b.y0, b.y1]) {
              const [px, py] = window.knotsReview.api.pagePoint('sonar', x, y);
              const [sx, sy] = [Math.round((px - r.left) * dpr), Math.round((py - r.top) * dpr)];
              for (let dy = -1; dy <= 1; dy++) {
                const d = ctx.getImageData(sx, sy + dy, 1, 1).data;
                if (Math.abs(d[0] - c[0]) + Math.abs(d[1] - c[1]) + Math.abs(d[2] - c[2]) < 60) return true;
              }
            }
          }
          return false;
        }""",
        [box, list(colour)],
    ))


def test_proposals_are_drawn_on_the_next_pairs_and_saved_only_when_accepted(
    page: Any, server: Server
) -> None:
    ids, auto = corrected_pair(server)
    before = {pid: len(db_boxes(server, pid)) for pid in ids[:4]}
    open_review(page, ids[0])
    page.evaluate("document.querySelector('#propagate-count').value = '3'")
    page.dispatch_event("#propagate-count", "change")
    page.locator("#sonar-canvas").focus()
    # The correction: a manual box drawn over the automatic one.
    drag(page, "sonar", (auto["x0"], auto["y0"]), (auto["x1"], auto["y1"]), hold="Shift")
    settle(page)
    corrected = page.evaluate(f"{R}.selected()")
    assert corrected["source"] == "manual" and corrected["id"] is not None
    page.keyboard.press("t")
    page.wait_for_function(f"{R}.proposalPairs() > 0", timeout=15000)
    # Proposals are not boxes: nothing is written on the next pairs.
    assert {pid: len(db_boxes(server, pid)) for pid in ids[1:4]} == {pid: before[pid] for pid in ids[1:4]}

    page.keyboard.press("n")
    page.wait_for_function(f"window.knotsReview.shownId === {ids[1]}", timeout=15000)
    proposals = page.evaluate(f"{R}.proposals()")
    assert len(proposals) == 1 and proposals[0]["cls"] == corrected["cls"]
    proposal = proposals[0]
    page.evaluate(f"{R}.redraw()")
    assert shows_colour(page, proposal, CYAN)
    assert len(db_boxes(server, ids[1])) == before[ids[1]]

    page.keyboard.press("y")
    settle(page)
    saved = db_boxes(server, ids[1])
    assert len(saved) == before[ids[1]] + 1
    assert any(xyxy(b) == pytest.approx(xyxy(proposal), abs=0.01) for b in saved)
    assert page.evaluate(f"{R}.proposals()") == []

    remaining = page.evaluate(f"{R}.proposalPairs()")
    page.keyboard.press("Shift+Y")
    page.wait_for_function(f"{R}.proposalPairs() === 0", timeout=15000)
    grown = [pid for pid in ids[2:4] if len(db_boxes(server, pid)) == before[pid] + 1]
    assert len(grown) == remaining >= 1
    # The help overlay lists the keys, from the one key table.
    page.keyboard.press("?")
    help_text = page.inner_text("#help-dialog")
    assert "propose the selected" in help_text and "Shift+Y" in help_text
