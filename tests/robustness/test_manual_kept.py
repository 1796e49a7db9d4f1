"""Re-running auto-labelling never changes a manual box: not its place, class, version or history."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session, select

from app.config import Settings, get_settings
from app.models import Box, BoxRevision, BoxSource
from app.web.main import create_app
from tests.jobs.test_autolabel import wait_for
from tests.support.accounts import bearer, make_user


@pytest.fixture
def job_client(settings: Settings) -> Iterator[TestClient]:
    app = create_app(settings, run_jobs=True)
    app.dependency_overrides[get_settings] = lambda: settings
    with TestClient(app, headers=bearer(make_user(settings.db_url, "job reviewer", "reviewer"))) as client:
        yield client


def _manual(session: Session, survey_id: int) -> dict[int, tuple]:  # type: ignore[type-arg]
    session.expire_all()
    rows = session.exec(select(Box).where(Box.survey_id == survey_id, Box.source == BoxSource.manual)).all()
    return {b.id: (b.x0, b.y0, b.x1, b.y1, b.label, b.version, b.updated_at) for b in rows}  # type: ignore[misc]


def test_rerunning_autolabel_keeps_manual_boxes(job_client: TestClient, bundle_zip, session: Session) -> None:  # type: ignore[no-untyped-def]
    admin = bearer(make_user(get_settings().db_url, "survey admin", "admin"))
    survey = job_client.post(
        "/api/surveys", content=bundle_zip.read_bytes(), headers={"Content-Type": "application/zip", **admin}
    ).json()
    body = {"kind": "autolabel", "survey_id": survey["id"], "params": {"preset": "default"}}
    assert wait_for(job_client, job_client.post("/api/jobs", json=body).json()["id"])["status"] == "done"
    pair_id = job_client.get(f"/api/surveys/{survey['id']}/pairs").json()["data"][0]["id"]
    auto = next(
        b
        for b in job_client.get(f"/api/pairs/{pair_id}").json()["boxes"]
        if b["source"] == "auto" and b["modality"] == "sonar"
    )
    accepted = job_client.post(f"/api/boxes/{auto['id']}/accept").json()
    job_client.patch(f"/api/boxes/{accepted['id']}", json={"version": 1, "y1": accepted["y1"] + 3})
    drawn = job_client.post(
        f"/api/pairs/{pair_id}/boxes",
        json={"modality": "sonar", "cls": "pan", "x0": 2, "y0": 3, "x1": 9, "y1": 30},
    ).json()
    before = _manual(session, survey["id"])
    revisions_before = len(session.exec(select(BoxRevision)).all())
    assert accepted["id"] in before and drawn["id"] in before
    for preset in ("paper", "default"):
        body["params"] = {"preset": preset}
        assert wait_for(job_client, job_client.post("/api/jobs", json=body).json()["id"])["status"] == "done"
        assert _manual(session, survey["id"]) == before
    assert len(session.exec(select(BoxRevision)).all()) == revisions_before
