"""box-store.js unit tests (tests/ui/js/box_store_test.js) in the test Chromium, on the server's origin."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from tests.ui.server import Server

pytestmark = pytest.mark.browser
JS = Path(__file__).parent / "js"
PAGE = """<!doctype html><meta charset="utf-8"><title>box-store.js tests</title>
<script type="module" src="/__tests__/box_store_test.js"></script>"""


def test_store_unit_tests_pass_in_the_browser(page: Any, server: Server) -> None:
    # The page and the test module are answered here; box-store.js and api.js come from the server.
    page.route("**/__tests__/store.html", lambda r: r.fulfill(body=PAGE, content_type="text/html"))
    page.route(
        "**/__tests__/box_store_test.js",
        lambda r: r.fulfill(body=(JS / "box_store_test.js").read_text(), content_type="text/javascript"),
    )
    page.goto("/__tests__/store.html")
    page.wait_for_function("window.storeTestResults !== undefined", timeout=20000)
    results = page.evaluate("window.storeTestResults")
    failed = [f"{r['name']}: {r['error']}" for r in results if not r["ok"]]
    assert not failed, "\n".join(failed)
    assert len(results) >= 11
