"""The audit trail: every box and review change with user, time, before and after; restoring old versions."""

from __future__ import annotations

from fastapi.testclient import TestClient


def _pair(client: TestClient, survey: dict) -> dict:  # type: ignore[type-arg]
    pair_id = client.get(f"/api/surveys/{survey['id']}/pairs").json()["data"][0]["id"]
    return client.get(f"/api/pairs/{pair_id}").json()  # type: ignore[no-any-return]


def test_history_lists_every_change_with_user_and_states(client: TestClient, survey: dict) -> None:  # type: ignore[type-arg]
    pair = _pair(client, survey)
    box = client.post(
        f"/api/pairs/{pair['id']}/boxes",
        json={"modality": "sonar", "label": "pot", "x0": 10, "y0": 20, "x1": 20, "y1": 40},
    ).json()
    client.patch(f"/api/boxes/{box['id']}", json={"version": 1, "x1": 25})
    client.delete(f"/api/boxes/{box['id']}", params={"version": 2})
    review = client.put(
        f"/api/pairs/{pair['id']}/review", json={"status": "reviewed", "version": pair["review"]["version"]}
    )
    assert review.status_code == 200
    history = client.get(f"/api/pairs/{pair['id']}/history").json()["data"]
    mine = [h for h in history if h["box_id"] in (box["id"], None)]
    assert [h["action"] for h in mine][:4] == ["review", "delete", "update", "create"]
    assert all(h["user"] == "test-admin" and h["at"] for h in mine[:4])
    review_entry, delete_entry, update_entry = mine[0], mine[1], mine[2]
    assert review_entry["before"]["status"] == "unreviewed" and review_entry["after"]["status"] == "reviewed"
    assert update_entry["before"]["x1"] == 20 and update_entry["after"]["x1"] == 25
    assert delete_entry["after"] is None and delete_entry["before"]["x1"] == 25


def test_restore_an_earlier_version_and_a_deleted_box(client: TestClient, survey: dict) -> None:  # type: ignore[type-arg]
    pair = _pair(client, survey)
    box = client.post(
        f"/api/pairs/{pair['id']}/boxes",
        json={"modality": "sonar", "label": "pot", "x0": 10, "y0": 20, "x1": 20, "y1": 40},
    ).json()
    client.patch(f"/api/boxes/{box['id']}", json={"version": 1, "x1": 30, "label": "pan"})
    history = client.get(f"/api/pairs/{pair['id']}/history").json()["data"]
    created = next(h for h in history if h["box_id"] == box["id"] and h["action"] == "create")
    stale = client.post(f"/api/revisions/{created['id']}/restore", json={"version": 1})
    assert stale.status_code == 409 and stale.json()["current"]["x1"] == 30
    restored = client.post(f"/api/revisions/{created['id']}/restore", json={"version": 2})
    assert restored.status_code == 200, restored.text
    assert (restored.json()["x1"], restored.json()["label"], restored.json()["version"]) == (20, "pot", 3)
    assert client.delete(f"/api/boxes/{box['id']}", params={"version": 3}).status_code == 204
    deleted = client.get(f"/api/pairs/{pair['id']}/history").json()["data"][0]
    assert deleted["action"] == "delete" and deleted["restorable"]
    back = client.post(f"/api/revisions/{deleted['id']}/restore", json={})
    assert back.status_code == 200 and back.json()["id"] == box["id"] and back.json()["x1"] == 20
    assert client.get(f"/api/pairs/{pair['id']}").json()["n_manual"] >= 1
    actions = [
        h["action"]
        for h in client.get(f"/api/pairs/{pair['id']}/history").json()["data"]
        if h["box_id"] == box["id"]
    ]
    assert actions[:2] == ["restore", "delete"]


def test_review_revision_is_not_restorable(client: TestClient, survey: dict) -> None:  # type: ignore[type-arg]
    pair = _pair(client, survey)
    client.put(
        f"/api/pairs/{pair['id']}/review", json={"status": "skipped", "version": pair["review"]["version"]}
    )
    entry = client.get(f"/api/pairs/{pair['id']}/history").json()["data"][0]
    assert entry["action"] == "review" and not entry["restorable"]
    assert client.post(f"/api/revisions/{entry['id']}/restore", json={}).status_code == 422


def test_restoring_an_optical_box_reruns_the_transfer(client: TestClient, survey: dict) -> None:  # type: ignore[type-arg]
    pair = _pair(client, survey)
    optical = next(b for b in pair["boxes"] if b["modality"] == "optical")
    on_object = {"x0": optical["x0"], "x1": optical["x1"]}

    def move(version: int, **coords: float) -> dict:  # type: ignore[type-arg]
        answer = client.patch(f"/api/boxes/{optical['id']}", json={"version": version, **coords})
        assert answer.status_code == 200, answer.text
        return answer.json()  # type: ignore[no-any-return]

    # Off the object (the automatic box goes), back on it (it returns), off again.
    off = move(optical["version"], x0=10, x1=26)
    assert not [b for b in off["retransfer"]["boxes"] if b["source"] == "auto"]
    back_on = move(off["version"], **on_object)
    off_again = move(back_on["version"], x0=10, x1=26)
    assert not [b for b in off_again["retransfer"]["boxes"] if b["source"] == "auto"]
    history = client.get(f"/api/pairs/{pair['id']}/history").json()["data"]
    on_revision = next(
        h
        for h in history
        if h["box_id"] == optical["id"] and h["after"] and h["after"]["x0"] == on_object["x0"]
    )
    # Restoring the on-object state must bring the automatic box back, as the edit did.
    restored = client.post(
        f"/api/revisions/{on_revision['id']}/restore", json={"version": off_again["version"]}
    )
    assert restored.status_code == 200, restored.text
    assert (restored.json()["x0"], restored.json()["x1"]) == (on_object["x0"], on_object["x1"])
    auto = [b for b in restored.json()["retransfer"]["boxes"] if b["source"] == "auto"]
    assert len(auto) == 1 and auto[0]["optical_box_id"] == optical["id"]
    stored = client.get(f"/api/pairs/{pair['id']}").json()["boxes"]
    assert [b["id"] for b in stored if b["source"] == "auto"] == [auto[0]["id"]]
