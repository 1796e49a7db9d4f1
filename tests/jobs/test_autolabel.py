"""The auto-label job through the API with the local executor: boxes, replacement, cancel, bad parameters."""

from __future__ import annotations

import time

from fastapi.testclient import TestClient
from sqlmodel import Session, func, select

from app.config import Settings
from app.models import Box, BoxSource, JobChunk


def wait_for(client: TestClient, job_id: int, timeout_s: float = 120) -> dict:  # type: ignore[type-arg]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        job = client.get(f"/api/jobs/{job_id}").json()
        if job["status"] in ("done", "failed", "cancelled"):
            return job
        time.sleep(0.2)
    raise AssertionError(f"job {job_id} did not finish: {job}")


def _auto_per_pair(session: Session, survey_id: int) -> dict[int, int]:
    rows = session.exec(
        select(Box.pair_id, func.count())
        .where(Box.survey_id == survey_id, Box.source == BoxSource.auto)
        .group_by(Box.pair_id)
    ).all()
    return dict(rows)


def test_autolabel_job_labels_every_pair_once_and_keeps_manual(
    client: TestClient, survey: dict, session: Session
) -> None:
    sid = survey["id"]
    manual_before = client.get(f"/api/surveys/{sid}").json()["counts"]["manual_boxes"]
    body = {"kind": "autolabel", "survey_id": sid, "params": {"preset": "default", "chunk_pairs": 2}}
    submitted = client.post("/api/jobs", json=body)
    assert submitted.status_code == 202 and submitted.json()["status"] == "queued"
    job = wait_for(client, submitted.json()["id"])
    assert job["status"] == "done", job["error"]
    assert job["done"] == job["total"] == 6 and job["result"]["auto_boxes"] == 6
    assert job["params"]["resolved"]["mapping"]  # the full parameter set is stored with the job
    assert (
        session.exec(select(func.count()).select_from(JobChunk).where(JobChunk.job_id == job["id"])).one()
        == 3
    )
    assert (
        _auto_per_pair(session, sid) == {p: 1 for p in _auto_per_pair(session, sid)}
        and len(_auto_per_pair(session, sid)) == 6
    )
    # A second run replaces the automatic boxes; manual ones are untouched.
    second = wait_for(
        client, client.post("/api/jobs", json=body | {"params": {"preset": "paper"}}).json()["id"]
    )
    assert second["status"] == "done"
    session.rollback()  # end the read snapshot, to see the second job's commits
    assert sorted(_auto_per_pair(session, sid).values()) == [1] * 6
    jobs_of_boxes = set(
        session.exec(select(Box.job_id).where(Box.survey_id == sid, Box.source == BoxSource.auto)).all()
    )
    assert jobs_of_boxes == {second["id"]}
    counts = client.get(f"/api/surveys/{sid}").json()["counts"]
    assert counts["manual_boxes"] == manual_before and counts["auto_boxes"] == 6
    listed = client.get("/api/jobs", params={"survey_id": sid}).json()
    assert listed["count"] == 2


def test_job_over_filtered_pairs(client: TestClient, survey: dict, session: Session) -> None:
    body = {"kind": "autolabel", "survey_id": survey["id"], "params": {"filters": {"has_manual": True}}}
    job = wait_for(client, client.post("/api/jobs", json=body).json()["id"])
    assert job["status"] == "done" and job["total"] == 3
    pairs = client.get(f"/api/surveys/{survey['id']}/pairs", params={"has_auto": "true"}).json()["data"]
    assert all(p["n_manual"] == 1 for p in pairs) and len(pairs) == 3


def test_bad_job_parameters_are_422_naming_the_field(client: TestClient, survey: dict) -> None:
    cases = [
        ({"kind": "autolabel", "survey_id": survey["id"], "params": {"preset": "fancy"}}, "preset"),
        (
            {"kind": "autolabel", "survey_id": survey["id"], "params": {"params": {"diffusion_step": 3}}},
            "diffusion_step",
        ),
        ({"kind": "autolabel", "survey_id": survey["id"], "params": {"colour": "red"}}, "colour"),
        ({"kind": "detect", "survey_id": survey["id"], "params": {"model_id": 42}}, "model_id"),
        (
            {"kind": "autolabel", "survey_id": survey["id"],
             "params": {"filters": {"label": "pot", "cls": "pan"}}},
            "cls",
        ),
    ]
    for body, word in cases:
        response = client.post("/api/jobs", json=body)
        assert response.status_code == 422, body
        assert word in str(response.json()["detail"])
    assert client.post("/api/jobs", json={"kind": "autolabel", "survey_id": 999}).status_code == 404


def test_events_stream_until_the_job_ends(client: TestClient, survey: dict) -> None:
    job_id = client.post("/api/jobs", json={"kind": "autolabel", "survey_id": survey["id"]}).json()["id"]
    statuses = []
    with client.stream("GET", f"/api/jobs/{job_id}/events") as stream:
        assert stream.headers["content-type"].startswith("text/event-stream")
        for line in stream.iter_lines():
            if line.startswith("data: "):
                import json

                statuses.append(json.loads(line[6:])["status"])
    assert statuses[-1] == "done"
    assert client.get("/api/jobs/999/events").status_code == 404


def test_job_fails_with_a_clear_error_when_a_frame_is_gone(
    client: TestClient, survey: dict, settings: Settings
) -> None:
    for stored in settings.store_dir.rglob("*.png"):
        stored.unlink()
    job = wait_for(
        client, client.post("/api/jobs", json={"kind": "autolabel", "survey_id": survey["id"]}).json()["id"]
    )
    assert job["status"] == "failed"
    assert "cannot be read" in job["error"] and job["finished_at"] is not None
    # The dispatcher carries on with the next job.
    follow_up = client.post("/api/jobs", json={"kind": "autolabel", "survey_id": survey["id"]}).json()
    assert wait_for(client, follow_up["id"])["status"] == "failed"
