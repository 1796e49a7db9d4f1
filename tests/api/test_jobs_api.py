"""The jobs API without a running executor: queued jobs stay queued and cancel at once."""

from __future__ import annotations

from fastapi.testclient import TestClient


def test_cancel_of_a_queued_job_is_immediate_and_final(client: TestClient, survey: dict) -> None:
    job = client.post("/api/jobs", json={"kind": "autolabel", "survey_id": survey["id"]}).json()
    assert job["status"] == "queued" and job["params"]["preset"] == "default"
    cancelled = client.post(f"/api/jobs/{job['id']}/cancel").json()
    assert cancelled["status"] == "cancelled" and cancelled["finished_at"] is not None
    again = client.post(f"/api/jobs/{job['id']}/cancel").json()
    assert again["status"] == "cancelled"
    assert client.get(f"/api/surveys/{survey['id']}").json()["counts"]["auto_boxes"] == 0


def test_unknown_kind_and_job_are_clear(client: TestClient, survey: dict) -> None:
    assert client.get("/api/jobs/12345").status_code == 404
    assert client.post("/api/jobs", json={"kind": "teleport"}).status_code == 422
