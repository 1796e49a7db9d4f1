"""Review page speed on loopback: time to interactive, next pair with prefetch, edit save server time.

Run: `nice -n 10 .venv/bin/python benchmarks/bench_ui.py [--pairs 12] [--repeat 7]`. It simulates a
survey at the simulator's full sonar resolution (512 beams x 1500 ranges), starts the real server
with a Server-Timing header on every answer, and drives Debian's Chromium. Interactive is counted
from navigation start to the first pair drawn (both images recoloured, boxes, side panel); next
pair from the key press to the next pair drawn, after the prefetch settled. Prints numbers (median,
every run, and the range); asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def timed_app() -> Any:
    """The real app with a `Server-Timing: app;dur=<ms>` header measuring each request in the server."""
    from app.web.main import create_app

    app = create_app()
    inner = app.build_middleware_stack

    def build() -> Any:
        stack = inner()

        async def timing(scope: dict[str, Any], receive: Any, send: Any) -> None:
            if scope["type"] != "http":
                await stack(scope, receive, send)
                return
            start = time.perf_counter()

            async def send_with_timing(message: dict[str, Any]) -> None:
                if message["type"] == "http.response.start":
                    ms = (time.perf_counter() - start) * 1000
                    message.setdefault("headers", [])
                    message["headers"] = [
                        *message["headers"],
                        (b"server-timing", f"app;dur={ms:.2f}".encode()),
                    ]
                await send(message)

            await stack(scope, receive, send_with_timing)

        return timing

    app.build_middleware_stack = build  # type: ignore[method-assign]
    return app


def median(values: list[float]) -> float:
    return statistics.median(values) if values else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=12)
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--n-beams", type=int, default=512)
    parser.add_argument("--n-ranges", type=int, default=1500)
    args = parser.parse_args()

    from playwright.sync_api import sync_playwright

    from tests.ui.server import CHROMIUM, CHROMIUM_ARGS, sign_in, start_server

    work = Path(tempfile.mkdtemp(prefix="bench-ui-"))
    t0 = time.perf_counter()
    server = start_server(
        work,
        pairs=args.pairs,
        seed=5,
        n_beams=args.n_beams,
        n_ranges=args.n_ranges,
        factory="benchmarks.bench_ui:timed_app",
    )
    setup_s = time.perf_counter() - t0
    try:
        ids = [
            p["id"]
            for p in server.client.get(
                f"/api/surveys/{server.survey_id}/pairs", params={"limit": 1000}
            ).json()["data"]
        ]
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
            context = browser.new_context(viewport={"width": 1366, "height": 768}, base_url=server.url)
            sign_in(context, server.url)
            page = context.new_page()
            # Interactive: navigation start to the first pair drawn with both images and boxes.
            interactive = []
            for i in range(args.repeat):
                page.goto(f"/pairs/{ids[i % len(ids)]}")
                page.wait_for_function("window.knotsReview && window.knotsReview.ready", timeout=30000)
                interactive.append(page.evaluate("window.knotsReview.timings.interactiveMs"))
            # Next pair with prefetch: key press to the next pair drawn, after the prefetch settled.
            page.goto(f"/pairs/{ids[0]}")
            page.wait_for_function("window.knotsReview && window.knotsReview.ready", timeout=30000)
            nav = []
            for i in range(min(args.repeat, len(ids) - 1)):
                page.wait_for_timeout(400)
                page.keyboard.press("n")
                page.wait_for_function(
                    f"document.body.dataset.pairId === '{ids[i + 1]}' && "
                    "window.knotsReview.timings.lastNavMs !== undefined && "
                    f"window.knotsReview.shownId === {ids[i + 1]}",
                    timeout=30000,
                )
                page.wait_for_timeout(50)
                nav.append(page.evaluate("window.knotsReview.timings.lastNavMs"))
            # Edit saves: draw a box, then nudge it; each save's server time from Server-Timing.
            page.evaluate("window.knotsReview.api.serverTimings.length = 0")
            x0, y0 = page.evaluate("window.knotsReview.api.pagePoint('sonar', 100, 300)")
            x1, y1 = page.evaluate("window.knotsReview.api.pagePoint('sonar', 140, 380)")
            page.mouse.move(x0, y0)
            page.mouse.down()
            page.mouse.move(x1, y1, steps=5)
            page.mouse.up()
            for _ in range(args.repeat * 3):
                page.evaluate("window.knotsReview.api.settle()")
                page.keyboard.press("ArrowRight")
            page.evaluate("window.knotsReview.api.settle()")
            timings = page.evaluate("window.knotsReview.api.serverTimings")
            patch_ms = [t["ms"] for t in timings if t["method"] == "PATCH"]
            post_ms = [t["ms"] for t in timings if t["method"] == "POST"]
            browser.close()
        result = {
            "setup_s": round(setup_s, 1),
            "sonar_frame": f"{args.n_beams}x{args.n_ranges}",
            "review_interactive_ms": round(median(interactive), 1),
            "review_interactive_ms_all": [round(v, 1) for v in interactive],
            "review_interactive_ms_range": [round(min(interactive), 1), round(max(interactive), 1)],
            "next_pair_prefetched_ms": round(median(nav), 1),
            "next_pair_prefetched_ms_all": [round(v, 1) for v in nav],
            "next_pair_prefetched_ms_range": [round(min(nav), 1), round(max(nav), 1)] if nav else None,
            "edit_save_server_ms": round(median(patch_ms), 2),
            "edit_save_server_ms_max": round(max(patch_ms), 2) if patch_ms else None,
            "n_saves": len(patch_ms),
            "create_box_server_ms": round(median(post_ms), 2),
            "targets_ms": {"review_interactive": 300, "next_pair_prefetched": 50, "edit_save_server": 50},
        }
        print(json.dumps(result, indent=2))
    finally:
        server.stop()


if __name__ == "__main__":
    main()
