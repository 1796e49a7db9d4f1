"""A pair's audit trail through the API: boxes an import wrote or removed restore like drawn ones, and
revisions written before every revision had one snapshot shape still read and restore."""

from __future__ import annotations

import io
import json
import zipfile

from fastapi.testclient import TestClient
from sqlalchemy import text

from app.config import Settings
from app.db import engine_for
from tests.support.bundles import N_BEAMS, N_RANGES, OBJECT_COLS, OBJECT_ROWS, yolo_line


def _yolo_zip(stem: str, class_id: int) -> bytes:
    box = (OBJECT_COLS[0] - 4, OBJECT_ROWS[0], OBJECT_COLS[1] + 4, OBJECT_ROWS[1])
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        archive.writestr(f"labels/{stem}.txt", yolo_line(class_id, box, N_BEAMS, N_RANGES) + "\n")
    return buffer.getvalue()


def _import_manual(client: TestClient, survey_id: int, body: bytes) -> dict:  # type: ignore[type-arg]
    response = client.post(
        f"/api/surveys/{survey_id}/import",
        params={"format": "yolo", "source": "manual", "replace": "true"},
        content=body,
        headers={"Content-Type": "application/octet-stream"},
    )
    assert response.status_code == 200, response.text
    return response.json()  # type: ignore[no-any-return]


def test_restore_a_manual_box_an_import_replaced(client: TestClient, survey: dict) -> None:  # type: ignore[type-arg]
    first = client.get(f"/api/surveys/{survey['id']}/pairs").json()["data"][0]
    pair = client.get(f"/api/pairs/{first['id']}").json()
    drawn = next(b for b in pair["boxes"] if b["source"] == "manual" and b["modality"] == "sonar")
    # A pan replaces the bundle's manual pot on this pair (its file name is the sonar frame's).
    stored = _import_manual(client, survey["id"], _yolo_zip("s_0000", class_id=2))["stored"]
    assert stored["boxes"] == 1 and stored["pairs"] == 1
    history = client.get(f"/api/pairs/{pair['id']}/history").json()["data"]
    removed = next(h for h in history if h["box_id"] == drawn["id"] and h["action"] == "delete")
    imported = next(h for h in history if h["action"] == "import")
    back = client.post(f"/api/revisions/{removed['id']}/restore", json={})
    assert back.status_code == 200, back.text
    assert removed["restorable"] and removed["before"]["modality"] == "sonar"
    assert imported["after"]["modality"] == "sonar" and imported["after"]["cls"] == "pan"
    assert (back.json()["id"], back.json()["cls"], back.json()["modality"]) == (drawn["id"], "pot", "sonar")
    assert back.json()["range_m"] == drawn["range_m"]
    after = client.get(f"/api/pairs/{pair['id']}").json()
    assert sorted(b["cls"] for b in after["boxes"] if b["source"] == "manual") == ["pan", "pot"]
    assert after["n_manual"] == 2
    # The imported box is restorable too: delete it, then bring it back from its import entry.
    pan = next(b for b in after["boxes"] if b["source"] == "manual" and b["cls"] == "pan")
    assert client.delete(f"/api/boxes/{pan['id']}", params={"version": pan["version"]}).status_code == 204
    again = client.post(f"/api/revisions/{imported['id']}/restore", json={})
    assert again.status_code == 200, again.text
    assert (again.json()["id"], again.json()["cls"]) == (pan["id"], "pan")


def test_an_import_never_gives_its_boxes_the_ids_of_boxes_it_replaced(
    client: TestClient, survey: dict  # type: ignore[type-arg]
) -> None:
    first = client.get(f"/api/surveys/{survey['id']}/pairs").json()["data"][0]
    # The newest box of the survey: the id SQLite would hand out again once it is deleted.
    drawn = client.post(
        f"/api/pairs/{first['id']}/boxes",
        json={"modality": "sonar", "cls": "person", "x0": 2, "y0": 150, "x1": 9, "y1": 160},
    ).json()
    _import_manual(client, survey["id"], _yolo_zip("s_0000", class_id=2))
    boxes = client.get(f"/api/pairs/{first['id']}").json()["boxes"]
    imported = next(b for b in boxes if b["source"] == "manual" and b["cls"] == "pan")
    assert imported["id"] > drawn["id"]
    history = client.get(f"/api/pairs/{first['id']}/history").json()["data"]
    removed = next(h for h in history if h["box_id"] == drawn["id"] and h["action"] == "delete")
    back = client.post(f"/api/revisions/{removed['id']}/restore", json={})
    assert back.status_code == 200, back.text
    kept = {b["id"]: b["cls"] for b in client.get(f"/api/pairs/{first['id']}").json()["boxes"]}
    assert kept[drawn["id"]] == "person" and kept[imported["id"]] == "pan"


def test_history_from_before_the_one_snapshot_shape_reads_and_restores(
    client: TestClient, survey: dict, settings: Settings  # type: ignore[type-arg]
) -> None:
    from alembic import command

    from app.migrate import alembic_config, check, upgrade_head

    first = client.get(f"/api/surveys/{survey['id']}/pairs").json()["data"][0]
    detail = client.post(f"/api/pairs/{first['id']}/retransfer", json={}).json()
    auto = next(b for b in detail["boxes"] if b["source"] == "auto")
    drawn = next(b for b in detail["boxes"] if b["source"] == "manual")
    accepted = client.post(f"/api/boxes/{auto['id']}/accept").json()
    assert accepted["parent_box_id"] == auto["id"]
    command.downgrade(alembic_config(settings.db_url), "0004")
    # What the old code wrote: the accepted box's origin only in the revision, imports without modality.
    old_shape = {"cls": "pot", "x0": 30.0, "y0": 100.0, "x1": 40.0, "y1": 108.0, "source": "manual"}
    gone_id = accepted["id"] + 1000
    with engine_for(settings.db_url).begin() as connection:
        connection.execute(
            text("UPDATE box_revision SET \"before\" = :before WHERE action = 'accept'"),
            {"before": json.dumps(auto)},
        )
        for box_id, action, side in ((drawn["id"], "import", "after"), (gone_id, "delete", "before")):
            connection.execute(
                text(f"INSERT INTO box_revision (box_id, pair_id, action, at, \"{side}\") "
                     "VALUES (:box_id, :pair_id, :action, :at, :state)"),
                {"box_id": box_id, "pair_id": first["id"], "action": action, "at": "2026-12-01 10:00:00",
                 "state": json.dumps(old_shape)},
            )
    upgrade_head(settings.db_url)
    check(settings.db_url)
    assert client.get(f"/api/boxes/{accepted['id']}").json()["parent_box_id"] == auto["id"]
    history = client.get(f"/api/pairs/{first['id']}/history").json()["data"]
    imported = next(h for h in history if h["action"] == "import")
    assert imported["restorable"] and imported["after"]["modality"] == "sonar"
    assert imported["after"]["id"] == drawn["id"] and imported["after"]["x0"] == 30.0
    # A box that is gone and never showed its modality: no restore offered, and a clear refusal.
    unknown = next(h for h in history if h["box_id"] == gone_id)
    assert not unknown["restorable"]
    refused = client.post(f"/api/revisions/{unknown['id']}/restore", json={})
    assert refused.status_code == 422 and "sonar or optical" in refused.text
    back = client.post(f"/api/revisions/{imported['id']}/restore", json={"version": drawn["version"]})
    assert back.status_code == 200, back.text
    assert (back.json()["id"], back.json()["x0"], back.json()["modality"]) == (drawn["id"], 30.0, "sonar")
