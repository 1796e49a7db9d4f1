"""Pair lists (filters, keyset pages), pair detail and review status with versions."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from app.services import pairs as pairs_service


def _pairs(client: TestClient, survey_id: int, **params: object) -> dict:  # type: ignore[type-arg]
    response = client.get(f"/api/surveys/{survey_id}/pairs", params=params)
    assert response.status_code == 200, response.text
    return response.json()


def test_pages_walk_every_pair_once_in_time_order(client: TestClient, survey: dict) -> None:
    seen: list[int] = []
    cursor = None
    while True:
        params = {"limit": 4} | ({"cursor": cursor} if cursor else {})
        page = _pairs(client, survey["id"], **params)
        assert page["count"] == 6
        seen += [p["index"] for p in page["data"]]
        cursor = page["next_cursor"]
        if cursor is None:
            break
    assert seen == list(range(6))


def test_count_stops_at_the_cap_and_says_so(
    client: TestClient, survey: dict, monkeypatch: pytest.MonkeyPatch  # type: ignore[type-arg]
) -> None:
    """Past the cap (10 000; 4 here) the list answers the cap and `count_capped`, on every page."""
    monkeypatch.setattr(pairs_service, "COUNT_CAP", 4)
    first = _pairs(client, survey["id"], limit=2)
    assert (first["count"], first["count_capped"]) == (4, True)
    assert len(first["data"]) == 2
    deeper = _pairs(client, survey["id"], limit=2, cursor=first["next_cursor"])
    assert (deeper["count"], deeper["count_capped"]) == (4, True)
    # A filter that matches fewer than the cap is counted exactly.
    small = _pairs(client, survey["id"], has_manual="true")
    assert (small["count"], small["count_capped"]) == (3, False)
    monkeypatch.setattr(pairs_service, "COUNT_CAP", 6)
    exact = _pairs(client, survey["id"])
    assert (exact["count"], exact["count_capped"]) == (6, False)


def test_neighbours_and_summary_fields(client: TestClient, survey: dict) -> None:
    data = _pairs(client, survey["id"])["data"]
    assert data[0]["prev_id"] is None and data[0]["next_id"] == data[1]["id"]
    assert data[-1]["next_id"] is None and data[-1]["prev_id"] == data[-2]["id"]
    assert data[0]["n_manual"] == 1 and data[1]["n_manual"] == 0
    assert data[0]["classes"] == ["pot"]


def test_filters_by_manual_status_class_and_time(client: TestClient, survey: dict) -> None:
    sid = survey["id"]
    assert _pairs(client, sid, has_manual="true")["count"] == 3
    assert _pairs(client, sid, has_manual="false")["count"] == 3
    assert _pairs(client, sid, label="pot")["count"] == 3
    assert _pairs(client, sid, label="person")["count"] == 0
    assert _pairs(client, sid, cls="pot")["count"] == 3  # the deprecated name of the filter
    clash = client.get(f"/api/surveys/{sid}/pairs", params={"label": "pot", "cls": "person"})
    assert clash.status_code == 422 and "cls" in clash.json()["detail"] and "label" in clash.json()["detail"]
    assert _pairs(client, sid, t_from=100.15, t_to=100.35)["count"] == 2
    # Manual boxes without automatic ones: IOU 0, a disagreement.
    assert _pairs(client, sid, iou_below=0.5)["count"] == 3
    assert _pairs(client, sid, disagree="true")["count"] == 3
    first = _pairs(client, sid)["data"][0]
    client.put(f"/api/pairs/{first['id']}/review", json={"status": "reviewed", "version": 1})
    assert [p["id"] for p in _pairs(client, sid, status="reviewed")["data"]] == [first["id"]]
    assert _pairs(client, sid, status="unreviewed")["count"] == 5


def test_bad_cursor_and_limit_say_what_to_fix(client: TestClient, survey: dict) -> None:
    response = client.get(f"/api/surveys/{survey['id']}/pairs", params={"cursor": "nonsense!"})
    assert response.status_code == 422 and "cursor" in str(response.json()["detail"])
    assert client.get(f"/api/surveys/{survey['id']}/pairs", params={"limit": 5000}).status_code == 422
    assert client.get("/api/surveys/999/pairs").status_code == 404


def test_detail_has_frames_geometry_boxes_and_review(client: TestClient, survey: dict) -> None:
    pair = _pairs(client, survey["id"])["data"][0]
    detail = client.get(f"/api/pairs/{pair['id']}").json()
    assert detail["sonar"]["width"] == 64 and detail["sonar"]["height"] == 200
    assert len(detail["sonar"]["geometry"]["bearings_deg"]) == 64
    assert detail["sonar"]["fan"]["width_px"] > 0
    assert detail["optical"]["url_raw"].endswith("undistort=0")
    sources = sorted((b["modality"], b["source"]) for b in detail["boxes"])
    assert sources == [("optical", "imported"), ("sonar", "manual")]
    manual = next(b for b in detail["boxes"] if b["source"] == "manual")
    assert manual["range_m"][0] < manual["range_m"][1] and manual["bearing_deg"][0] < manual["bearing_deg"][1]
    assert detail["matches"] == [
        {"auto_id": None, "manual_id": manual["id"], "iou": 0.0, "cls": "pot", "label": "pot"}
    ]
    assert detail["review"] == {
        "status": "unreviewed",
        "reviewer": None,
        "reviewed_at": None,
        "version": 1,
        "no_object": False,
    }


def test_review_with_stale_version_is_409_and_changes_nothing(client: TestClient, survey: dict) -> None:
    pair_id = _pairs(client, survey["id"])["data"][0]["id"]
    ok = client.put(
        f"/api/pairs/{pair_id}/review", json={"status": "skipped", "no_object": True, "version": 1}
    )
    assert ok.status_code == 200 and ok.json()["version"] == 2 and ok.json()["no_object"] is True
    stale = client.put(f"/api/pairs/{pair_id}/review", json={"status": "reviewed", "version": 1})
    assert stale.status_code == 409
    assert stale.json()["current"]["version"] == 2 and stale.json()["current"]["status"] == "skipped"
    assert client.get(f"/api/pairs/{pair_id}").json()["review"]["status"] == "skipped"


def test_retransfer_writes_auto_boxes_matching_manual(client: TestClient, survey: dict) -> None:
    pair_id = _pairs(client, survey["id"])["data"][0]["id"]
    detail = client.post(f"/api/pairs/{pair_id}/retransfer", json={"preset": "default"}).json()
    auto = [b for b in detail["boxes"] if b["source"] == "auto"]
    assert len(auto) == 1 and auto[0]["label"] == "pot"
    assert detail["matches"][0]["iou"] > 0.5  # the engine finds the planted object
    assert (
        detail["azimuth_bands"][0]["col0"] < auto[0]["x1"]
        and detail["azimuth_bands"][0]["col1"] > auto[0]["x0"]
    )
    # Again: replaced, not added.
    again = client.post(f"/api/pairs/{pair_id}/retransfer", json={"preset": "paper"}).json()
    assert len([b for b in again["boxes"] if b["source"] == "auto"]) == 1
    bad = client.post(
        f"/api/pairs/{pair_id}/retransfer", json={"preset": "default", "params": {"closing_px": -3}}
    )
    assert bad.status_code == 422 and "closing_px" in str(bad.json()["detail"])
