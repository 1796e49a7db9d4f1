"""The auto-label job stores each automatic box's transfer confidence; exports carry it as the score."""

from __future__ import annotations

import io
import json
import math
import zipfile

import pytest
from fastapi.testclient import TestClient

from tests.jobs.test_autolabel import wait_for


def _job(client: TestClient, **body: object) -> dict:  # type: ignore[type-arg]
    response = client.post("/api/jobs", json=body)
    assert response.status_code == 202, response.text
    job = wait_for(client, response.json()["id"])
    assert job["status"] == "done", job
    return job


def test_autolabel_job_writes_confidences_and_label_studio_scores_them(
    client: TestClient, survey: dict
) -> None:  # type: ignore[type-arg]
    sid = survey["id"]
    _job(client, kind="autolabel", survey_id=sid, params={"preset": "default", "chunk_pairs": 2})
    pairs = client.get(f"/api/surveys/{sid}/pairs", params={"order": "confidence"}).json()["data"]
    confidences = {}
    for summary in pairs:
        auto = [b for b in client.get(f"/api/pairs/{summary['id']}").json()["boxes"] if b["source"] == "auto"]
        assert auto and all(0.0 < b["confidence"] <= 1.0 for b in auto)
        assert summary["confidence"] == pytest.approx(math.prod(b["confidence"] for b in auto), abs=1e-12)
        confidences[summary["index"]] = [b["confidence"] for b in auto]
    assert [p["confidence"] for p in pairs] == sorted(p["confidence"] for p in pairs)
    job = _job(client, kind="export", survey_id=sid, params={"format": "labelstudio"})
    archive = zipfile.ZipFile(io.BytesIO(client.get(job["result"]["download"]).content))
    tasks = json.loads(archive.read("tasks.json"))
    scores = sorted(r["score"] for t in tasks for r in t["predictions"][0]["result"])
    assert scores == sorted(c for values in confidences.values() for c in values)
