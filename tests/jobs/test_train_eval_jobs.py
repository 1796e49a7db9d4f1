"""Training (polar and fan, compared) and evaluation jobs on a tiny survey, offline (slow)."""

from __future__ import annotations

import os
import tempfile
import time

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session, func, select

os.environ.setdefault("YOLO_CONFIG_DIR", tempfile.mkdtemp(prefix="knots-yolo-config-"))
os.environ["YOLO_OFFLINE"] = "1"

from app.models import Box, BoxSource, DetectionModel  # noqa: E402
from tests.jobs.test_autolabel import wait_for  # noqa: E402
from tests.support.bundles import CLASSES  # noqa: E402

TRAIN = {"epochs": 1, "imgsz": 64, "batch": 4, "test_manual": True}


def _submit(client: TestClient, kind: str, survey_id: int, **params: object) -> int:
    response = client.post("/api/jobs", json={"kind": kind, "survey_id": survey_id, "params": params})
    assert response.status_code == 202, response.text
    return int(response.json()["id"])


@pytest.mark.slow
def test_train_both_views_then_evaluate(client: TestClient, survey: dict, session: Session) -> None:  # type: ignore[type-arg]
    sid = survey["id"]
    assert wait_for(client, _submit(client, "autolabel", sid))["status"] == "done"
    job = wait_for(client, _submit(client, "train", sid, views=["polar", "fan"], **TRAIN), timeout_s=300)
    assert job["status"] == "done", job
    result = job["result"]
    assert set(result["views"]) == {"polar", "fan"} and result["best_view"] in ("polar", "fan")
    for view, outcome in result["views"].items():
        assert outcome["splits"]["test"] == 3  # the manually labelled pairs are held out
        assert set(outcome["test_manual"]) == {*CLASSES, "all"}
        assert outcome["history"][0]["epoch"] == 1 and "train_box_loss" in outcome["history"][0]["losses"]
        model = session.get(DetectionModel, outcome["model_id"])
        assert model is not None and model.survey_id == sid and view in model.name
    assert job["done"] == job["total"] == 2  # epochs over both views

    model_id = result["views"]["polar"]["model_id"]
    job = wait_for(
        client,
        _submit(client, "evaluate", sid, model_id=model_id, against="manual", imgsz=64, store_conf=0.0),
        timeout_s=120,
    )
    assert job["status"] == "done", job
    metrics = job["result"]["metrics"]
    assert metrics["pot"]["instances"] == 3 and metrics["all"]["images"] == 3
    session.rollback()  # a new read transaction sees the job's commits
    stored = session.exec(
        select(func.count()).select_from(Box).where(Box.source == BoxSource.prediction)
    ).one()
    assert stored == job["result"]["predictions_stored"] > 0


@pytest.mark.slow
def test_cancel_stops_training_between_epochs(client: TestClient, survey: dict, session: Session) -> None:  # type: ignore[type-arg]
    job_id = _submit(client, "train", survey["id"], epochs=200, imgsz=64, batch=4, boxes="manual")
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        job = client.get(f"/api/jobs/{job_id}").json()
        if job["done"] >= 1:
            break
        time.sleep(0.3)
    assert job["total"] == 200 and job["result"]["progress"]["epoch"] >= 1
    client.post(f"/api/jobs/{job_id}/cancel")
    job = wait_for(client, job_id, timeout_s=120)
    assert job["status"] == "cancelled" and job["done"] < 200, job
    assert session.exec(select(func.count()).select_from(DetectionModel)).one() == 0


def test_bad_training_parameters(client: TestClient, survey: dict) -> None:  # type: ignore[type-arg]
    for params, field in (
        ({"views": ["side"]}, "views"),
        ({"epochs": 0}, "epochs"),
        ({"model": "x.pt"}, "model"),
    ):
        response = client.post(
            "/api/jobs", json={"kind": "train", "survey_id": survey["id"], "params": params}
        )
        assert response.status_code == 422 and field in response.text
    response = client.post(
        "/api/jobs", json={"kind": "evaluate", "survey_id": survey["id"], "params": {"model_id": 12345}}
    )
    assert response.status_code == 422 and "model_id" in response.text


@pytest.mark.slow
def test_optical_model_from_the_imported_optical_labels(
    client: TestClient, survey: dict, session: Session
) -> None:  # type: ignore[type-arg]
    job = wait_for(
        client,
        _submit(client, "train", survey["id"], modality="optical", epochs=1, imgsz=64, batch=4),
        timeout_s=300,
    )
    assert job["status"] == "done", job
    outcome = job["result"]["views"]["polar"]
    assert sum(outcome["splits"].values()) == 6  # one per optical frame of the six pairs
    model = session.get(DetectionModel, outcome["model_id"])
    assert model is not None and "optical" in model.name
    # it is a detection model of the survey's classes, ready for the optical detection job
    response = client.post(
        "/api/jobs",
        json={"kind": "detect", "survey_id": survey["id"], "params": {"model_id": model.id, "conf": 0.0}},
    )
    assert response.status_code == 202
    assert wait_for(client, response.json()["id"], timeout_s=120)["status"] == "done"
