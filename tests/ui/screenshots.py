"""Screenshots of the review page for the README: `.venv/bin/python -m tests.ui.screenshots`.

Simulates a full-resolution survey, auto-labels it, adds a manual box next to an automatic one
(so the IOU label shows), and saves the polar and fan views into docs/images/.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from tests.ui.server import CHROMIUM, CHROMIUM_ARGS, ROOT, sign_in, start_server

OUT = ROOT / "docs" / "images"


def main() -> None:
    from playwright.sync_api import sync_playwright

    server = start_server(
        Path(tempfile.mkdtemp(prefix="shots-")), pairs=10, seed=5, n_beams=512, n_ranges=1500
    )
    try:
        pairs = server.client.get(f"/api/surveys/{server.survey_id}/pairs", params={"limit": 100}).json()[
            "data"
        ]
        candidates = []
        for p in pairs:
            detail = server.client.get(f"/api/pairs/{p['id']}").json()
            area = detail["sonar"]["width"] * detail["sonar"]["height"]
            for b in detail["boxes"]:
                size = (b["x1"] - b["x0"]) * (b["y1"] - b["y0"])
                # A compact automatic box shows the overlay best.
                if b["source"] == "auto" and b["modality"] == "sonar" and size < 0.02 * area:
                    candidates.append((size, p, b))
        _, best, box = max(candidates, key=lambda c: c[0])
        dx, dy = max(1.0, (box["x1"] - box["x0"]) * 0.12), max(2.0, (box["y1"] - box["y0"]) * 0.15)
        server.client.post(
            f"/api/pairs/{best['id']}/boxes",
            json={
                "modality": "sonar",
                "label": box["label"],
                "x0": box["x0"] + dx,
                "y0": box["y0"] - dy,
                "x1": box["x1"] + dx,
                "y1": box["y1"] + dy,
            },
        ).raise_for_status()
        OUT.mkdir(parents=True, exist_ok=True)
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
            context = browser.new_context(viewport={"width": 1366, "height": 768}, base_url=server.url)
            sign_in(context, server.url)
            page = context.new_page()
            for view in ("polar", "fan"):
                page.goto(f"/pairs/{best['id']}")
                page.wait_for_function("window.knotsReview && window.knotsReview.ready", timeout=30000)
                page.evaluate(f"window.knotsReview.api.setView('{view}')")
                # No zoom or gain by hand: the first view frames the boxes and automatic contrast
                # makes the dim simulated frames readable.
                page.wait_for_function(
                    f"(window.knotsReview.api.shownSonar()?.src || '').includes('view={view}')", timeout=30000
                )
                page.locator("#sonar-canvas").focus()
                page.keyboard.press("Tab")  # select a box so its handles and readout show
                page.wait_for_timeout(200)
                page.screenshot(path=str(OUT / f"review-{view}.png"))
            page.evaluate("window.knotsReview.api.setView('polar')")
            browser.close()
    finally:
        server.stop()
    print(f"wrote {OUT / 'review-polar.png'} and {OUT / 'review-fan.png'}")


if __name__ == "__main__":
    main()
