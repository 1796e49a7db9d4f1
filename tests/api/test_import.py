"""Importing boxes through the API: a Label Studio tasks .zip (what an export job downloads) as well as
its JSON, raw or as a multipart field."""

from __future__ import annotations

import io
import zipfile

from fastapi.testclient import TestClient
from sqlmodel import Session, select

from app.models import Box, BoxSource, Modality
from tests.jobs.conftest import client as client  # this module's app runs the export job
from tests.jobs.test_autolabel import wait_for
from tests.support.bundles import OBJECT_COLS, OBJECT_ROWS


def _labelstudio_zip(
    client: TestClient,  # noqa: F811
    survey_id: int,
) -> bytes:
    response = client.post(
        "/api/jobs",
        json={
            "kind": "export",
            "survey_id": survey_id,
            "params": {"format": "labelstudio", "boxes": "manual"},
        },
    )
    assert response.status_code == 202, response.text
    job = wait_for(client, response.json()["id"])
    assert job["status"] == "done", job
    download = client.get(job["result"]["download"])
    assert download.status_code == 200
    return download.content


def _imported(session: Session) -> list[Box]:
    session.rollback()  # a new read transaction sees the import's commit
    return list(
        session.exec(
            select(Box).where(Box.source == BoxSource.imported, Box.modality == Modality.sonar)
        ).all()
    )


def test_label_studio_zip_imports_through_the_api(
    client: TestClient,  # noqa: F811
    survey: dict,
    session: Session,  # type: ignore[type-arg]
) -> None:
    body = _labelstudio_zip(client, survey["id"])
    assert zipfile.ZipFile(io.BytesIO(body)).namelist()  # a real zip, as the docs offer
    raw = client.post(
        f"/api/surveys/{survey['id']}/import",
        params={"format": "labelstudio"},
        content=body,
        headers={"Content-Type": "application/zip"},
    )
    assert raw.status_code == 200, raw.text
    assert len(raw.json()["matched"]) == 3 and raw.json()["stored"]["boxes"] == 3
    boxes = _imported(session)
    assert len(boxes) == 3
    assert all(abs(b.x0 - OBJECT_COLS[0]) < 0.01 and abs(b.y1 - OBJECT_ROWS[1]) < 0.01 for b in boxes)
    # The same file as a multipart field (the browser's form upload) replaces them, never duplicates.
    form = client.post(
        f"/api/surveys/{survey['id']}/import",
        params={"format": "labelstudio"},
        files={"file": ("tasks.zip", body, "application/zip")},
    )
    assert form.status_code == 200, form.text
    assert form.json()["stored"]["boxes"] == 3
    assert len(_imported(session)) == 3


def test_label_studio_zip_without_tasks_is_a_clear_error(
    client: TestClient,
    survey: dict,  # type: ignore[type-arg]  # noqa: F811
) -> None:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        archive.writestr("readme.txt", "no tasks here")
    response = client.post(
        f"/api/surveys/{survey['id']}/import",
        params={"format": "labelstudio"},
        content=buffer.getvalue(),
        headers={"Content-Type": "application/zip"},
    )
    assert response.status_code == 422 and "no JSON task list" in response.text, response.text
