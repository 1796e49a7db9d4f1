"""Surveys, survey and dashboard pages, static caching, and the browser's geometry against the core's."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.core.geometry import SonarSpec, fan_layout, polar_point_to_xy_m
from tests.ui.helpers import open_review
from tests.ui.server import Server


@pytest.mark.browser
def test_surveys_page_lists_counts_and_starts_a_job(page: Any, server: Server) -> None:
    page.goto("/")
    row = page.locator(f"tr[data-survey='{server.survey_id}']")
    row.wait_for()
    counts = server.client.get(f"/api/surveys/{server.survey_id}").json()["counts"]
    cells = row.locator("td.num").all_inner_texts()
    assert cells == [str(counts[k]) for k in ("pairs", "reviewed", "auto_boxes", "manual_boxes")]
    before = server.client.get("/api/jobs", params={"survey_id": server.survey_id}).json()["data"]
    newest_before = max((j["id"] for j in before), default=0)
    row.get_by_label(re.compile("Preset for")).select_option("paper")
    row.get_by_role("button", name="Auto-label").click()
    # The row of the job this click started, wherever earlier jobs of the list landed.
    job = page.locator(".job-list li[data-job]").first
    page.wait_for_function(
        "(n) => { const li = document.querySelector('.job-list li[data-job]');"
        " return li && Number(li.dataset.job) > n && li.dataset.status === 'done'; }",
        arg=newest_before,
        timeout=60000,
    )
    assert int(job.get_attribute("data-job") or 0) > newest_before
    assert "done" in job.inner_text()
    # Put the survey back on the default preset for the other tests.
    done = server.client.post(
        "/api/jobs",
        json={"kind": "autolabel", "survey_id": server.survey_id, "params": {"preset": "default"}},
    ).json()
    for _ in range(300):
        if server.client.get(f"/api/jobs/{done['id']}").json()["status"] in ("done", "failed"):
            break
        page.wait_for_timeout(100)


@pytest.mark.browser
def test_survey_page_grid_filters_and_review_in_order(page: Any, server: Server) -> None:
    page.goto(f"/surveys/{server.survey_id}")
    page.locator("#pair-grid a").first.wait_for()
    total = server.client.get(f"/api/surveys/{server.survey_id}/pairs", params={"limit": 1000}).json()
    assert page.locator("#pair-grid a").count() == len(total["data"])
    page.get_by_text(re.compile(r"RMS [0-9.]+ px over \d+ views")).wait_for()
    page.get_by_label("auto, no manual").check()
    page.get_by_role("button", name="Apply").click()
    want = server.client.get(
        f"/api/surveys/{server.survey_id}/pairs",
        params={"has_auto": "true", "has_manual": "false", "limit": 1000},
    ).json()["data"]
    page.wait_for_function(f"document.querySelectorAll('#pair-grid a').length === {len(want)}")
    assert want, "the simulated survey should have pairs with automatic boxes only"
    page.get_by_role("link", name="Review the filtered set in order").click()
    page.wait_for_function("window.knotsReview && window.knotsReview.ready", timeout=15000)
    assert page.evaluate("document.body.dataset.pairId") == str(want[0]["id"])
    page.wait_for_function("window.knotsReview.state.queue !== null")
    assert page.evaluate("window.knotsReview.state.queue") == [p["id"] for p in want]


@pytest.mark.browser
def test_dashboard_draws_table_and_charts(page: Any, server: Server) -> None:
    page.goto(f"/surveys/{server.survey_id}/dashboard")
    page.locator("table.table1").first.wait_for()
    assert page.locator("table.table1 th[scope=row]", has_text="all").count() == 1
    # The histogram's bins, as the chart holds them (issue 15: tests read the chart's data, not pixels).
    page.wait_for_function("document.querySelector('#hist').chart !== undefined")
    assert len(page.evaluate("JSON.parse(document.querySelector('#hist').dataset.chart).labels")) >= 10
    api = server.client.get(f"/api/surveys/{server.survey_id}/dashboard").json()
    assert api["table"]["all"]["n"] == sum(api["histogram"]["counts"]["all"])
    page.locator("#dash-compare").select_option("paper,default")
    page.get_by_role("button", name="Show").click()
    page.wait_for_function("document.querySelectorAll('table.table1').length === 3", timeout=60000)
    with page.expect_download() as download:
        page.get_by_role("button", name="Download CSV").click()
    text = Path(download.value.path()).read_text()
    assert text.startswith("run,class,n,") and "\npaper," in text and "\ndefault," in text


def test_static_files_are_cached_by_content_hash(server: Server) -> None:
    html = server.client.get(f"/surveys/{server.survey_id}").text
    url = re.search(r'src="(/static/js/survey\.js\?v=[0-9a-f]+)"', html)
    assert url, "the page should load its script from a hashed URL"
    hashed = server.client.get(url.group(1))
    assert hashed.status_code == 200 and "immutable" in hashed.headers["cache-control"]
    plain = server.client.get("/static/js/survey.js")
    assert plain.headers["cache-control"] == "no-cache"
    again = server.client.get("/static/js/survey.js", headers={"If-None-Match": plain.headers["etag"]})
    assert again.status_code == 304
    assert '"/static/js/api.js": "/static/js/api.js?v=' in html  # module imports get hashed URLs too
    assert server.client.get("/static/../app/web/main.py").status_code == 404
    assert server.client.get("/pairs/999999").status_code == 404


@pytest.mark.browser
def test_browser_geometry_matches_the_core(page: Any, server: Server) -> None:
    pid = server.client.get(f"/api/surveys/{server.survey_id}/pairs").json()["data"][0]["id"]
    open_review(page, pid)
    survey = server.client.get(f"/api/surveys/{server.survey_id}").json()
    detail = server.client.get(f"/api/pairs/{pid}").json()
    geometry = SonarSpec.from_json(survey["sonar"]).geometry(detail["sonar"]["height"])
    layout = fan_layout(geometry)
    rng = np.random.default_rng(1)
    points = [
        (float(x), float(y))
        for x, y in zip(
            rng.uniform(0, geometry.n_beams, 20), rng.uniform(0, geometry.n_ranges, 20), strict=True
        )
    ]
    js = page.evaluate(
        "pts => pts.map(([x, y]) => [...window.knotsReview.state.geo.polarToFan(x, y),"
        " ...window.knotsReview.state.geo.fanToPolar(...window.knotsReview.state.geo.polarToFan(x, y))])",
        points,
    )
    for (x, y), (u, v, bx, by) in zip(points, js, strict=True):
        xm, ym = polar_point_to_xy_m(y, x, geometry)
        pu, pv = layout.to_px(np.array(xm), np.array(ym))
        assert abs(u - float(pu)) < 1e-6 and abs(v - float(pv)) < 1e-6
        assert abs(bx - x) < 1e-6 and abs(by - y) < 1e-6


@pytest.mark.browser
def test_sign_in_page_returns_to_the_asked_page(browser: Any, server: Server) -> None:
    from tests.ui.server import PASSWORD, USER

    context = browser.new_context(viewport={"width": 1366, "height": 768}, base_url=server.url)
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    pid = server.client.get(f"/api/surveys/{server.survey_id}/pairs").json()["data"][0]["id"]
    page.goto(f"/pairs/{pid}")
    assert "/login?next=" in page.url
    page.get_by_label("User name").fill(USER)
    page.get_by_label("Password").fill("wrong password")
    page.get_by_role("button", name="Sign in").click()
    page.get_by_role("alert").filter(has_text="password").wait_for()
    page.get_by_label("Password").fill(PASSWORD)
    page.get_by_role("button", name="Sign in").click()
    page.wait_for_function("window.knotsReview && window.knotsReview.ready", timeout=15000)
    assert page.url.endswith(f"/pairs/{pid}")
    assert USER in page.inner_text(".who")
    page.get_by_role("button", name="Sign out").click()
    page.wait_for_url("**/login")
    context.close()
    assert not errors


@pytest.mark.browser
def test_upload_a_bundle_with_progress_and_see_problems(page: Any, server: Server, tmp_path: Path) -> None:
    from tests.support.bundles import make_bundle
    from tests.support.bundles import zip_folder as zip_bundle

    page.expected_statuses.add(422)  # the broken upload is refused on purpose
    good = zip_bundle(make_bundle(tmp_path / "good", n_pairs=3), tmp_path / "good.zip")
    bad = tmp_path / "bad.zip"
    bad.write_bytes(b"this is not a zip file")
    page.goto("/")
    page.locator("tr[data-survey]").first.wait_for()
    rows = page.locator("tr[data-survey]").count()
    page.set_input_files("#upload-file", str(bad))
    page.get_by_role("button", name="Upload").click()
    page.locator("#upload-problems li").first.wait_for()
    assert page.locator("tr[data-survey]").count() == rows
    page.set_input_files("#upload-file", str(good))
    page.get_by_label("Name").fill("uploaded in the browser")
    page.get_by_role("button", name="Upload").click()
    page.get_by_role("link", name="uploaded in the browser").wait_for(timeout=30000)
    assert page.locator("tr[data-survey]").count() == rows + 1
    assert page.locator("#upload-problems li").count() == 0
    # The all-surveys dashboard covers the new survey too.
    page.goto("/dashboard")
    page.locator("table.table1").first.wait_for()
    assert page.locator("#dash-survey option", has_text="uploaded in the browser").count() == 1


@pytest.mark.browser
def test_export_job_offers_its_zip(page: Any, server: Server) -> None:
    page.goto(f"/surveys/{server.survey_id}")
    form = page.locator("#export-form")
    form.get_by_label("Format").select_option("yolo")
    form.get_by_role("button", name="Export").click()
    link = page.get_by_role("link", name="Download .zip")
    link.wait_for(timeout=60000)
    resp = server.client.get(link.get_attribute("href"))
    assert resp.status_code == 200 and resp.content[:2] == b"PK"
    page.goto(f"/surveys/{server.survey_id}/dashboard")
    page.locator("#evaluations p, #evaluations table").first.wait_for()
