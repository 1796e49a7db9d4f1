"""Export jobs (YOLO, Label Studio, COCO) with a .zip download, and importing boxes back."""

from __future__ import annotations

import io
import json
import zipfile
from datetime import timedelta
from pathlib import Path

import pytest
import yaml
from fastapi.testclient import TestClient
from sqlalchemy import update
from sqlmodel import Session, col, func, select

from app.config import Settings
from app.models import Box, BoxSource, Job, JobKind, JobStatus, Modality, utcnow
from tests.jobs.test_autolabel import wait_for
from tests.support.accounts import bearer, make_user
from tests.support.bundles import CLASSES, OBJECT_COLS, OBJECT_ROWS


def _run(client: TestClient, survey_id: int, **params: object) -> dict:  # type: ignore[type-arg]
    response = client.post("/api/jobs", json={"kind": "export", "survey_id": survey_id, "params": params})
    assert response.status_code == 202, response.text
    job = wait_for(client, response.json()["id"])
    assert job["status"] == "done", job
    return job


def _zip(client: TestClient, job: dict) -> zipfile.ZipFile:  # type: ignore[type-arg]
    response = client.get(job["result"]["download"])
    assert response.status_code == 200 and response.headers["content-type"] == "application/zip"
    return zipfile.ZipFile(io.BytesIO(response.content))


def test_yolo_export_job_and_download(client: TestClient, survey: dict) -> None:  # type: ignore[type-arg]
    job = _run(client, survey["id"], format="yolo", boxes="manual", chunk_pairs=2)
    archive = _zip(client, job)
    names = set(archive.namelist())
    data = yaml.safe_load(archive.read("data.yaml"))
    assert "path" not in data and data["names"] == dict(enumerate(CLASSES))
    labels = sorted(n for n in names if n.startswith("labels/"))
    assert len(labels) == 3 and job["result"]["pairs"] == 3  # the manually labelled pairs only
    assert {n.replace("labels/", "images/").replace(".txt", ".png") for n in labels} <= names
    line = archive.read(labels[0]).decode().split()
    assert line[0] == "1"  # pot
    assert abs(float(line[1]) * 64 - sum(OBJECT_COLS) / 2) < 0.5
    assert abs(float(line[2]) * 200 - sum(OBJECT_ROWS) / 2) < 0.5


def test_fan_view_yolo_export_imports_back_onto_the_polar_frames(
    client: TestClient, survey: dict, session: Session
) -> None:  # type: ignore[type-arg]
    # Labels drawn (here: exported) on fan images come back as polar boxes over the same object.
    job = _run(client, survey["id"], format="yolo", boxes="manual", view="fan")
    archive = _zip(client, job)
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as labels:
        for name in archive.namelist():
            if name.startswith("labels/") or name == "data.yaml":
                labels.writestr(name, archive.read(name))
    response = client.post(
        f"/api/surveys/{survey['id']}/import",
        params={"format": "yolo", "view": "fan"},
        content=buffer.getvalue(),
        headers={"Content-Type": "application/octet-stream"},
    )
    assert response.status_code == 200, response.text
    assert len(response.json()["matched"]) == 3
    boxes = session.exec(
        select(Box).where(Box.source == BoxSource.imported, Box.modality == Modality.sonar)
    ).all()
    assert len(boxes) == 3
    # The fan rectangle's polar cover holds the object, a few columns and rows wider at most.
    (c0, c1), (r0, r1) = OBJECT_COLS, OBJECT_ROWS
    for b in boxes:
        assert b.x0 <= c0 + 0.5 and b.x1 >= c1 - 0.5 and b.y0 <= r0 + 0.5 and b.y1 >= r1 - 0.5, b
        assert b.x1 - b.x0 <= (c1 - c0) + 6 and b.y1 - b.y0 <= (r1 - r0) + 6, b
    refused = client.post(
        f"/api/surveys/{survey['id']}/import",
        params={"format": "yolo", "view": "fan", "modality": "optical"},
        content=buffer.getvalue(),
        headers={"Content-Type": "application/octet-stream"},
    )
    assert refused.status_code == 422 and "fan" in refused.text
    not_yolo = client.post(
        f"/api/surveys/{survey['id']}/import",
        params={"format": "labelstudio", "view": "fan"},
        content=b"[]",
        headers={"Content-Type": "application/octet-stream"},
    )
    assert not_yolo.status_code == 422 and "view=fan is for YOLO labels" in not_yolo.text


def test_export_of_a_missing_job_or_bad_params(client: TestClient, survey: dict) -> None:  # type: ignore[type-arg]
    assert client.get("/api/jobs/999/download").status_code == 404
    bad = client.post(
        "/api/jobs", json={"kind": "export", "survey_id": survey["id"], "params": {"format": "voc"}}
    )
    assert bad.status_code == 422 and "format" in bad.text


def test_label_studio_export_then_import_as_manual(
    client: TestClient, survey: dict, session: Session
) -> None:  # type: ignore[type-arg]
    job = _run(client, survey["id"], format="labelstudio", boxes="manual")
    archive = _zip(client, job)
    tasks = json.loads(archive.read("tasks.json"))
    assert len(tasks) == 3 and all(t["annotations"][0]["result"] for t in tasks)
    assert {"config.xml", "config_paired.xml"} <= set(archive.namelist())
    assert all(f"images/{t['data']['stem']}.png" in archive.namelist() for t in tasks)
    # imported again as "imported" sonar boxes: one per labelled pair, at the same place
    body = archive.read("tasks.json")
    response = client.post(
        f"/api/surveys/{survey['id']}/import",
        params={"format": "labelstudio"},
        content=body,
        headers={"Content-Type": "application/octet-stream"},
    )
    assert response.status_code == 200, response.text
    report = response.json()
    assert len(report["matched"]) == 3 and report["stored"]["boxes"] == 3
    boxes = session.exec(
        select(Box).where(Box.source == BoxSource.imported, Box.modality == Modality.sonar)
    ).all()
    assert len(boxes) == 3
    assert all(abs(b.x0 - OBJECT_COLS[0]) < 0.01 and abs(b.y1 - OBJECT_ROWS[1]) < 0.01 for b in boxes)
    # re-importing replaces, never duplicates; manual import refuses to overwrite manual boxes
    client.post(
        f"/api/surveys/{survey['id']}/import",
        params={"format": "labelstudio"},
        content=body,
        headers={"Content-Type": "application/octet-stream"},
    )
    n = session.exec(
        select(func.count())
        .select_from(Box)
        .where(Box.source == BoxSource.imported, Box.modality == Modality.sonar)
    ).one()
    assert n == 3
    manual = client.post(
        f"/api/surveys/{survey['id']}/import",
        params={"format": "labelstudio", "source": "manual"},
        content=body,
        headers={"Content-Type": "application/octet-stream"},
    )
    assert manual.status_code == 200 and manual.json()["stored"]["boxes"] == 0
    assert len(manual.json()["stored"]["skipped_pairs"]) == 3


def test_coco_export_job(client: TestClient, survey: dict) -> None:  # type: ignore[type-arg]
    job = _run(client, survey["id"], format="coco", boxes="manual")
    doc = json.loads(_zip(client, job).read("coco.json"))
    assert [c["name"] for c in doc["categories"]] == CLASSES and [c["id"] for c in doc["categories"]] == [
        1,
        2,
        3,
    ]
    assert len(doc["images"]) == 3 and len(doc["annotations"]) == 3
    assert sorted(a["id"] for a in doc["annotations"]) == [1, 2, 3]
    assert {a["image_id"] for a in doc["annotations"]} == {im["id"] for im in doc["images"]}


def test_import_of_garbage_is_a_clear_error(client: TestClient, survey: dict) -> None:  # type: ignore[type-arg]
    response = client.post(
        f"/api/surveys/{survey['id']}/import",
        params={"format": "coco"},
        content=b"{not json",
        headers={"Content-Type": "application/octet-stream"},
    )
    assert response.status_code == 422 and "malformed JSON" in response.text


def test_fan_yolo_export_with_manual_test_set(client: TestClient, survey: dict) -> None:  # type: ignore[type-arg]
    import cv2
    import numpy as np

    job = _run(client, survey["id"], format="yolo", view="fan", test_manual=True, boxes="auto")
    archive = _zip(client, job)
    assert job["result"]["splits"]["test"] == 3  # the manually labelled pairs, with their manual boxes
    test_labels = [n for n in archive.namelist() if n.startswith("labels/test/")]
    assert len(test_labels) == 3 and all(archive.read(n).strip() for n in test_labels)
    image = cv2.imdecode(
        np.frombuffer(
            archive.read(test_labels[0].replace("labels/", "images/").replace(".txt", ".png")), np.uint8
        ),
        cv2.IMREAD_UNCHANGED,
    )
    assert image.shape != (200, 64)  # rendered fan frames, not the polar ones


def test_yolo_export_trains_wherever_it_is_unpacked(
    client: TestClient, survey: dict, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:  # type: ignore[type-arg]
    # What the survey page's Export button sends; the zip is unpacked somewhere and trained from elsewhere.
    monkeypatch.setenv("YOLO_CONFIG_DIR", str(tmp_path / "yolo-config"))
    pytest.importorskip("ultralytics")
    from app.ml.yolo import ensure_offline

    ensure_offline()
    from ultralytics.data.utils import check_det_dataset

    job = _run(client, survey["id"], format="yolo", boxes="reviewed_else_auto", view="polar")
    unpacked = tmp_path / "downloads" / "survey-yolo"
    _zip(client, job).extractall(unpacked)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    data = check_det_dataset(str(unpacked / "data.yaml"), autodownload=False)
    for split in ("train", "val"):
        folder = Path(data[split])
        assert folder == (unpacked / "images" / split).resolve() and any(folder.iterdir()), data
    assert data["names"] == dict(enumerate(CLASSES))


def _as_label_studio_export(tasks: list[dict]) -> list[dict]:  # type: ignore[type-arg]
    """What Label Studio gives back after importing our tasks: ids and annotation metadata added."""
    for i, task in enumerate(tasks, start=1):
        task["id"] = i
        for annotation in task.get("annotations", []):
            annotation.update(id=1000 + i, created_at="2026-01-01T00:00:00Z", completed_by=1)
    return tasks


def test_label_studio_export_holds_the_images_its_tasks_point_at(
    client: TestClient, survey: dict, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:  # type: ignore[type-arg]
    converter = pytest.importorskip("label_studio_sdk.converter")
    from label_studio_sdk._extensions.label_studio_tools.core.utils import io as ls_io

    job = _run(client, survey["id"], format="labelstudio", boxes="manual", view="polar")
    unpacked = tmp_path / "survey-labelstudio"
    archive = _zip(client, job)
    archive.extractall(unpacked)
    tasks = json.loads((unpacked / "tasks.json").read_text())
    assert len(tasks) == 3
    # Label Studio serves /data/local-files/?d=<path> from LABEL_STUDIO_LOCAL_FILES_DOCUMENT_ROOT, the
    # unpacked folder; the SDK resolves the URLs the same way.
    monkeypatch.setattr(ls_io, "LOCAL_FILES_DOCUMENT_ROOT", str(unpacked))
    for task in tasks:
        for key in ("image", "optical"):
            path = Path(ls_io.resolve_local_storage_file(task["data"][key]))
            assert path.is_file() and path.is_relative_to(unpacked), (key, task["data"])
        assert task["data"]["image"].endswith(f"images/{task['data']['stem']}.png")
    exported = tmp_path / "label-studio-export.json"
    exported.write_text(json.dumps(_as_label_studio_export(tasks)))
    sdk = converter.Converter(
        config=(unpacked / "config.xml").read_text(), project_dir=None, download_resources=True
    )
    sdk.convert(str(exported), str(tmp_path / "sdk"), "YOLO_WITH_IMAGES", is_dir=False)
    copied = sorted((tmp_path / "sdk" / "images").iterdir())
    labels = sorted((tmp_path / "sdk" / "labels").iterdir())
    assert len(copied) == 3 and len(labels) == 3
    originals = {(unpacked / "images" / f"{t['data']['stem']}.png").read_bytes() for t in tasks}
    assert {p.read_bytes() for p in copied} == originals
    assert all(p.read_text().split()[0] == "1" for p in labels)  # the pot, the survey's class 1


def _zip_path(settings: Settings, job: dict) -> Path:  # type: ignore[type-arg]
    return settings.data_dir / "exports" / f"job_{job['id']}.zip"


def test_deleting_an_export_removes_its_zip_and_its_row(
    client: TestClient, survey: dict, settings: Settings
) -> None:  # type: ignore[type-arg]
    job = _run(client, survey["id"], format="coco", boxes="manual")
    kept = _run(client, survey["id"], format="coco", boxes="manual")
    assert _zip_path(settings, job).is_file()
    assert client.delete(f"/api/exports/{job['id']}").status_code == 204
    assert not _zip_path(settings, job).exists()
    assert client.get(f"/api/jobs/{job['id']}").status_code == 404
    assert client.get(f"/api/jobs/{job['id']}/download").status_code == 404
    listed = [j["id"] for j in client.get("/api/jobs", params={"survey_id": survey["id"]}).json()["data"]]
    assert job["id"] not in listed and kept["id"] in listed
    assert client.get(f"/api/jobs/{kept['id']}/download").status_code == 200  # the other one is untouched
    again = client.delete(f"/api/exports/{job['id']}")
    assert again.status_code == 404 and "not found" in again.json()["detail"]


def test_an_export_still_running_or_another_job_is_not_deleted(
    client: TestClient, survey: dict, session: Session
) -> None:  # type: ignore[type-arg]
    running = Job(kind=JobKind.export, survey_id=survey["id"], status=JobStatus.running, params={})
    autolabel = Job(kind=JobKind.autolabel, survey_id=survey["id"], status=JobStatus.done, params={})
    session.add_all([running, autolabel])
    session.commit()
    refused = client.delete(f"/api/exports/{running.id}")
    assert refused.status_code == 409 and "cancel it first" in refused.json()["detail"]
    assert client.delete(f"/api/exports/{autolabel.id}").status_code == 404
    assert client.get(f"/api/jobs/{running.id}").status_code == 200
    assert client.get(f"/api/jobs/{autolabel.id}").status_code == 200


def test_deleting_an_export_needs_a_reviewer_and_the_csrf_token(
    client: TestClient, survey: dict, settings: Settings
) -> None:  # type: ignore[type-arg]
    job = _run(client, survey["id"], format="coco", boxes="manual")
    viewer = bearer(make_user(settings.db_url, "vera", "viewer"))
    refused = client.delete(f"/api/exports/{job['id']}", headers=viewer)
    assert refused.status_code == 403 and "reviewer" in refused.json()["detail"]
    password = "correct horse battery"
    make_user(settings.db_url, "rita", "reviewer", password=password)
    with TestClient(client.app) as browser:  # signed in by cookie, as the survey page is
        signed_in = browser.post("/api/auth/login", json={"name": "rita", "password": password})
        csrf = signed_in.json()["csrf_token"]
        assert browser.delete(f"/api/exports/{job['id']}").status_code == 403  # no X-CSRF-Token
        assert _zip_path(settings, job).is_file()
        deleted = browser.delete(f"/api/exports/{job['id']}", headers={"X-CSRF-Token": csrf})
        assert deleted.status_code == 204
    assert not _zip_path(settings, job).exists()


def test_finishing_an_export_keeps_the_newest_per_survey(
    client: TestClient, survey: dict, settings: Settings, monkeypatch: pytest.MonkeyPatch
) -> None:  # type: ignore[type-arg]
    monkeypatch.setattr(settings, "export_keep", 2)
    first, second = (_run(client, survey["id"], format="coco", boxes="manual") for _ in range(2))
    assert _zip_path(settings, first).is_file() and "removed_exports" not in second["result"]
    third = _run(client, survey["id"], format="yolo", boxes="manual")
    assert third["result"]["removed_exports"] == [first["id"]]
    assert not _zip_path(settings, first).exists()
    assert client.get(f"/api/jobs/{first['id']}").status_code == 404
    assert _zip_path(settings, second).is_file() and _zip_path(settings, third).is_file()
    assert sorted(p.name for p in (settings.data_dir / "exports").iterdir()) == sorted(
        f"job_{j['id']}.zip" for j in (second, third)
    )


def test_finishing_an_export_deletes_those_older_than_the_age_limit(
    client: TestClient, survey: dict, settings: Settings, session: Session, monkeypatch: pytest.MonkeyPatch
) -> None:  # type: ignore[type-arg]
    monkeypatch.setattr(settings, "export_keep", 0)  # no count limit: only the age rule
    monkeypatch.setattr(settings, "export_max_age_days", 7)
    old, recent = (_run(client, survey["id"], format="coco", boxes="manual") for _ in range(2))
    session.execute(
        update(Job).where(col(Job.id) == old["id"]).values(finished_at=utcnow() - timedelta(days=8))
    )
    session.execute(
        update(Job).where(col(Job.id) == recent["id"]).values(finished_at=utcnow() - timedelta(days=6))
    )
    session.commit()
    newest = _run(client, survey["id"], format="coco", boxes="manual")
    assert newest["result"]["removed_exports"] == [old["id"]]
    assert not _zip_path(settings, old).exists()
    assert _zip_path(settings, recent).is_file() and _zip_path(settings, newest).is_file()
