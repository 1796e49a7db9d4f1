"""Proposals for a corrected box in the next pairs: they write nothing; accepting writes them all."""

from __future__ import annotations

from fastapi.testclient import TestClient
from sqlmodel import Session, func, select

from app.models import Box, BoxRevision
from tests.support.accounts import bearer, make_user
from tests.support.bundles import OBJECT_COLS, OBJECT_ROWS


def _pairs(client: TestClient, survey: dict) -> list[dict]:  # type: ignore[type-arg]
    return client.get(f"/api/surveys/{survey['id']}/pairs").json()["data"]  # type: ignore[no-any-return]


def _corrected_box(client: TestClient, pair_id: int) -> dict:  # type: ignore[type-arg]
    (c0, c1), (r0, r1) = OBJECT_COLS, OBJECT_ROWS
    body = {"modality": "sonar", "cls": "pot", "x0": c0, "y0": r0, "x1": c1, "y1": r1}
    response = client.post(f"/api/pairs/{pair_id}/boxes", json=body)
    assert response.status_code == 201, response.text
    return response.json()  # type: ignore[no-any-return]


def _counts(session: Session) -> tuple[int, int]:
    session.expire_all()
    boxes = session.exec(select(func.count()).select_from(Box)).one()
    revisions = session.exec(select(func.count()).select_from(BoxRevision)).one()
    return boxes, revisions


def test_proposals_follow_the_box_to_the_next_pairs_and_write_nothing(
    client: TestClient, survey: dict, session: Session  # type: ignore[type-arg]
) -> None:
    pairs = _pairs(client, survey)
    box = _corrected_box(client, pairs[0]["id"])
    before = _counts(session)
    response = client.post(f"/api/pairs/{pairs[0]['id']}/boxes/{box['id']}/propagate", params={"count": 3})
    assert response.status_code == 200, response.text
    body = response.json()
    assert _counts(session) == before
    proposals = body["proposals"]
    assert [p["pair_id"] for p in proposals] == [p["id"] for p in pairs[1:4]]
    for p in proposals:
        # The tiny survey's pot stands still: the same box, a clear match.
        assert abs(p["x0"] - box["x0"]) <= 1 and abs(p["y0"] - box["y0"]) <= 1
        assert p["x1"] - p["x0"] == box["x1"] - box["x0"] and p["cls"] == "pot"
        assert p["score"] > 0.5
    assert body["stopped"] is None


def test_proposals_stop_at_the_end_of_the_survey(client: TestClient, survey: dict) -> None:  # type: ignore[type-arg]
    pairs = _pairs(client, survey)
    box = _corrected_box(client, pairs[-2]["id"])
    url = f"/api/pairs/{pairs[-2]['id']}/boxes/{box['id']}/propagate"
    body = client.post(url, params={"count": 5}).json()
    assert [p["pair_id"] for p in body["proposals"]] == [pairs[-1]["id"]]
    assert "survey ends" in body["stopped"]


def test_accepting_all_proposals_writes_them_in_one_request(
    client: TestClient, survey: dict, session: Session  # type: ignore[type-arg]
) -> None:
    pairs = _pairs(client, survey)
    box = _corrected_box(client, pairs[0]["id"])
    proposals = client.post(
        f"/api/pairs/{pairs[0]['id']}/boxes/{box['id']}/propagate", params={"count": 4}
    ).json()["proposals"]
    keys = ("pair_id", "modality", "cls", "x0", "y0", "x1", "y1")
    response = client.post("/api/boxes", json={"boxes": [{k: p[k] for k in keys} for p in proposals]})
    assert response.status_code == 201, response.text
    assert response.json()["count"] == 4
    for p in proposals:
        detail = client.get(f"/api/pairs/{p['pair_id']}").json()
        manual = [b for b in detail["boxes"] if b["source"] == "manual" and b["modality"] == "sonar"]
        last = manual[-1]
        assert (last["x0"], last["y0"], last["x1"], last["y1"]) == (p["x0"], p["y0"], p["x1"], p["y1"])
        assert detail["n_manual"] == len(manual)
    actions = session.exec(select(BoxRevision.action).where(BoxRevision.pair_id == pairs[2]["id"])).all()
    assert "create" in actions


def test_a_bad_box_in_a_batch_writes_none(client: TestClient, survey: dict, session: Session) -> None:  # type: ignore[type-arg]
    pairs = _pairs(client, survey)
    good = {"pair_id": pairs[1]["id"], "modality": "sonar", "cls": "pot", "x0": 1, "y0": 1, "x1": 5, "y1": 5}
    bad = good | {"pair_id": pairs[2]["id"], "cls": "whale"}
    before = _counts(session)
    response = client.post("/api/boxes", json={"boxes": [good, bad]})
    assert response.status_code == 422
    assert "boxes[1]" in response.json()["detail"] and "whale" in response.json()["detail"]
    assert _counts(session) == before


def test_bad_count_is_422_naming_the_field(client: TestClient, survey: dict) -> None:  # type: ignore[type-arg]
    pairs = _pairs(client, survey)
    box = _corrected_box(client, pairs[0]["id"])
    url = f"/api/pairs/{pairs[0]['id']}/boxes/{box['id']}/propagate"
    for count in (0, 51, "ten"):
        response = client.post(url, params={"count": count})
        assert response.status_code == 422, count
        assert any(error["loc"][-1] == "count" for error in response.json()["detail"]), response.json()


def test_a_box_of_another_pair_is_refused(client: TestClient, survey: dict) -> None:  # type: ignore[type-arg]
    pairs = _pairs(client, survey)
    box = _corrected_box(client, pairs[0]["id"])
    response = client.post(f"/api/pairs/{pairs[1]['id']}/boxes/{box['id']}/propagate")
    assert response.status_code == 422
    assert f"belongs to pair {pairs[0]['id']}" in response.json()["detail"]


def test_viewers_may_not_ask_for_or_accept_proposals(
    client: TestClient, survey: dict, settings  # type: ignore[no-untyped-def,type-arg]
) -> None:
    pairs = _pairs(client, survey)
    box = _corrected_box(client, pairs[0]["id"])
    viewer = bearer(make_user(settings.db_url, "a-viewer", "viewer"))
    reviewer = bearer(make_user(settings.db_url, "a-reviewer", "reviewer"))
    url = f"/api/pairs/{pairs[0]['id']}/boxes/{box['id']}/propagate"
    assert client.post(url, headers=viewer).status_code == 403
    assert client.post(url, headers=reviewer).status_code == 200
    one = {"pair_id": pairs[1]["id"], "modality": "sonar", "cls": "pot", "x0": 1, "y0": 1, "x1": 5, "y1": 5}
    assert client.post("/api/boxes", json={"boxes": [one]}, headers=viewer).status_code == 403
    assert client.post("/api/boxes", json={"boxes": [one]}, headers=reviewer).status_code == 201
