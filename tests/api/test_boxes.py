"""Box edits: create, update, delete with versions (stale -> 409, nothing lost), accept, audit trail."""

from __future__ import annotations

from fastapi.testclient import TestClient
from sqlmodel import Session, select

from app.models import BoxRevision


def _first_pair(client: TestClient, survey: dict) -> dict:  # type: ignore[type-arg]
    pair_id = client.get(f"/api/surveys/{survey['id']}/pairs").json()["data"][1]["id"]
    return client.get(f"/api/pairs/{pair_id}").json()


def _new_box(client: TestClient, pair_id: int, **overrides: object) -> dict:  # type: ignore[type-arg]
    body = {"modality": "sonar", "cls": "pot", "x0": 10, "y0": 20, "x1": 20, "y1": 40} | overrides
    response = client.post(f"/api/pairs/{pair_id}/boxes", json=body)
    assert response.status_code == 201, response.text
    return response.json()


def test_create_update_delete_manual_box(client: TestClient, survey: dict, session: Session) -> None:
    pair = _first_pair(client, survey)
    box = _new_box(client, pair["id"])
    assert box["source"] == "manual" and box["version"] == 1 and box["range_m"][0] < box["range_m"][1]
    assert client.get(f"/api/pairs/{pair['id']}").json()["n_manual"] == 1
    moved = client.patch(f"/api/boxes/{box['id']}", json={"version": 1, "x0": 11, "x1": 21})
    assert moved.status_code == 200 and moved.json()["version"] == 2 and moved.json()["x0"] == 11
    assert client.delete(f"/api/boxes/{box['id']}", params={"version": 2}).status_code == 204
    assert client.get(f"/api/boxes/{box['id']}").status_code == 404
    actions = session.exec(
        select(BoxRevision.action).where(BoxRevision.box_id == box["id"]).order_by(BoxRevision.id)
    ).all()
    assert actions == ["create", "update", "delete"]


def test_stale_update_is_409_with_current_and_overwrites_nothing(client: TestClient, survey: dict) -> None:
    pair = _first_pair(client, survey)
    box = _new_box(client, pair["id"])
    first = client.patch(f"/api/boxes/{box['id']}", json={"version": 1, "y1": 50})
    assert first.status_code == 200
    stale = client.patch(f"/api/boxes/{box['id']}", json={"version": 1, "y1": 60, "cls": "pan"})
    assert stale.status_code == 409
    body = stale.json()
    assert "changed by someone else" in body["detail"]
    assert body["current"]["version"] == 2 and body["current"]["y1"] == 50
    now = client.get(f"/api/boxes/{box['id']}").json()
    assert now["y1"] == 50 and now["cls"] == "pot" and now["version"] == 2
    assert client.delete(f"/api/boxes/{box['id']}", params={"version": 1}).status_code == 409
    assert client.get(f"/api/boxes/{box['id']}").status_code == 200


def test_bad_boxes_are_422_naming_the_field(client: TestClient, survey: dict) -> None:
    pair = _first_pair(client, survey)
    pid = pair["id"]
    reversed_box = client.post(
        f"/api/pairs/{pid}/boxes",
        json={"modality": "sonar", "cls": "pot", "x0": 20, "y0": 20, "x1": 10, "y1": 40},
    )
    assert reversed_box.status_code == 422 and "x0 < x1" in str(reversed_box.json()["detail"])
    unknown = client.post(
        f"/api/pairs/{pid}/boxes",
        json={"modality": "sonar", "cls": "whale", "x0": 1, "y0": 1, "x1": 5, "y1": 5},
    )
    assert unknown.status_code == 422 and "whale" in unknown.json()["detail"]
    outside = client.post(
        f"/api/pairs/{pid}/boxes",
        json={"modality": "sonar", "cls": "pot", "x0": 100, "y0": 1, "x1": 120, "y1": 5},
    )
    assert outside.status_code == 422 and "outside" in outside.json()["detail"]
    clipped = _new_box(client, pid, x0=-5, x1=10)
    assert clipped["x0"] == 0


def test_accept_copies_auto_box_to_manual(client: TestClient, survey: dict) -> None:
    pair = _first_pair(client, survey)
    detail = client.post(f"/api/pairs/{pair['id']}/retransfer", json={}).json()
    auto = next(b for b in detail["boxes"] if b["source"] == "auto")
    assert client.patch(f"/api/boxes/{auto['id']}", json={"version": 1, "x0": 3}).status_code == 422
    accepted = client.post(f"/api/boxes/{auto['id']}/accept")
    assert accepted.status_code == 201
    manual = accepted.json()
    assert manual["source"] == "manual" and (manual["x0"], manual["y1"]) == (auto["x0"], auto["y1"])
    after = client.get(f"/api/pairs/{pair['id']}").json()
    assert after["n_manual"] == 1 and after["min_iou"] == 1.0
    assert after["matches"] == [{"auto_id": auto["id"], "manual_id": manual["id"], "iou": 1.0, "cls": "pot"}]


def test_optical_edit_reruns_transfer(client: TestClient, survey: dict) -> None:
    pair = _first_pair(client, survey)
    optical = next(b for b in pair["boxes"] if b["modality"] == "optical")
    # Move the optical box off the object: the transfer finds nothing there, or only a noise blip
    # it doubts (the review queue's least confident first), never the object's sure echo.
    moved = client.patch(f"/api/boxes/{optical['id']}", json={"version": 1, "x0": 10, "x1": 26})
    assert moved.status_code == 200
    retransfer = moved.json()["retransfer"]
    off = [b for b in retransfer["boxes"] if b["source"] == "auto"]
    missed = [m for m in retransfer["misses"] if m["optical_box_id"] == optical["id"]]
    assert len(off) + len(missed) == 1 and all(b["optical_box_id"] == optical["id"] for b in off)
    assert all(b["confidence"] < 0.35 for b in off), off
    back = client.patch(f"/api/boxes/{optical['id']}", json={"version": 2, "x0": 88, "x1": 104}).json()
    auto = [b for b in back["retransfer"]["boxes"] if b["source"] == "auto"]
    assert len(auto) == 1 and auto[0]["optical_box_id"] == optical["id"]
    drawn = _new_box(client, pair["id"], modality="optical", cls="pan", x0=20, y0=20, x1=40, y1=40)
    assert len(drawn["retransfer"]["azimuth_bands"]) == 2
