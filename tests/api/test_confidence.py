"""Transfer confidence: stored per automatic box and per pair, the pair list least confident first."""

from __future__ import annotations

from fastapi.testclient import TestClient
from sqlalchemy import update
from sqlmodel import Session, col

from app.models import Pair


def _pairs(client: TestClient, survey_id: int, **params: object) -> dict:  # type: ignore[type-arg]
    response = client.get(f"/api/surveys/{survey_id}/pairs", params=params)
    assert response.status_code == 200, response.text
    return response.json()


def _walk(client: TestClient, survey_id: int, **params: object) -> list[dict]:  # type: ignore[type-arg]
    rows: list[dict] = []  # type: ignore[type-arg]
    cursor = None
    while True:
        page = _pairs(client, survey_id, **params, **({"cursor": cursor} if cursor else {}))
        rows += page["data"]
        cursor = page["next_cursor"]
        if cursor is None:
            return rows


def test_retransfer_stores_each_auto_box_confidence_and_the_pairs(
    client: TestClient, survey: dict
) -> None:
    pair_id = _pairs(client, survey["id"])["data"][0]["id"]
    detail = client.post(f"/api/pairs/{pair_id}/retransfer", json={"preset": "default"}).json()
    auto = [b for b in detail["boxes"] if b["source"] == "auto"]
    assert len(auto) == 1 and 0.0 < auto[0]["confidence"] <= 1.0  # the planted pot stands out clearly
    assert all(b["confidence"] is None for b in detail["boxes"] if b["source"] != "auto")
    assert detail["confidence"] == auto[0]["confidence"]
    again = client.get(f"/api/pairs/{pair_id}").json()  # stored, not only answered
    assert [b["confidence"] for b in again["boxes"] if b["source"] == "auto"] == [auto[0]["confidence"]]
    summary = next(p for p in _pairs(client, survey["id"])["data"] if p["id"] == pair_id)
    assert summary["confidence"] == auto[0]["confidence"]
    others = [p for p in _pairs(client, survey["id"])["data"] if p["id"] != pair_id]
    assert others and all(p["confidence"] is None for p in others)
    # Accepting the automatic box makes a manual one: a reviewer's box carries no confidence.
    accepted = client.post(f"/api/boxes/{auto[0]['id']}/accept")
    assert accepted.status_code in (200, 201), accepted.text
    assert accepted.json()["confidence"] is None
    assert client.get(f"/api/pairs/{pair_id}").json()["confidence"] == auto[0]["confidence"]


def test_confidence_order_pages_least_certain_first_stable_on_ties(
    client: TestClient, survey: dict, session: Session
) -> None:
    sid = survey["id"]
    ids = [p["id"] for p in _pairs(client, sid)["data"]]
    # Ties on purpose: the keyset (confidence, id) must neither repeat nor skip a pair across pages.
    confidences = [0.3, 0.1, 0.3, None, 0.3, 0.1]
    for pid, value in zip(ids, confidences, strict=True):
        session.execute(update(Pair).where(col(Pair.id) == pid).values(confidence=value))
    session.commit()
    expected = [ids[1], ids[5], ids[0], ids[2], ids[4], ids[3]]  # least first, ties by id, none last
    for limit in (1, 2, 4, 100):
        walked = _walk(client, sid, order="confidence", limit=limit)
        assert [p["id"] for p in walked] == expected, limit
        assert [p["confidence"] for p in walked] == [0.1, 0.1, 0.3, 0.3, 0.3, None]
    # The filters still apply, and the count is the filtered one.
    page = _pairs(client, sid, order="confidence", has_manual="true", limit=2)
    assert page["count"] == 3
    with_manual = [ids[0], ids[2], ids[4]]  # make_bundle puts a manual box on every second pair
    walked = _walk(client, sid, order="confidence", has_manual="true", limit=2)
    assert [p["id"] for p in walked] == with_manual
    # Time order is still the default.
    assert [p["id"] for p in _walk(client, sid, limit=4)] == ids


def test_a_cursor_of_one_order_is_refused_in_the_other(client: TestClient, survey: dict) -> None:
    sid = survey["id"]
    by_confidence = _pairs(client, sid, order="confidence", limit=2)["next_cursor"]
    by_time = _pairs(client, sid, limit=2)["next_cursor"]
    wrong = client.get(f"/api/surveys/{sid}/pairs", params={"cursor": by_confidence, "limit": 2})
    assert wrong.status_code == 422 and "order" in str(wrong.json()["detail"])
    wrong = client.get(f"/api/surveys/{sid}/pairs", params={"cursor": by_time, "order": "confidence"})
    assert wrong.status_code == 422 and "order" in str(wrong.json()["detail"])
    assert client.get(f"/api/surveys/{sid}/pairs", params={"order": "random"}).status_code == 422


def test_a_pair_of_two_doubtful_boxes_is_less_confident_than_either() -> None:
    from types import SimpleNamespace

    from app.services.boxes import pair_confidence

    def boxes(*values: float | None) -> list[SimpleNamespace]:
        return [SimpleNamespace(confidence=v) for v in values]

    assert pair_confidence(boxes(0.5, 0.8)) == 0.4
    assert pair_confidence(boxes(0.5, None)) == 0.5  # a box from before confidences were stored
    assert pair_confidence(boxes(None)) is None and pair_confidence([]) is None
