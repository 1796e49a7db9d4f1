"""Optical detection: upload a tiny YOLO model (trained here, offline) and run the detection job."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session, func, select

os.environ.setdefault("YOLO_CONFIG_DIR", tempfile.mkdtemp(prefix="knots-yolo-config-"))
os.environ["YOLO_OFFLINE"] = "1"

from app.models import Box, BoxSource  # noqa: E402
from tests.jobs.test_autolabel import wait_for  # noqa: E402


@pytest.fixture(scope="module")
def tiny_weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from app.core.exchange import export_yolo
    from app.ml.yolo import train
    from tests.ml.yolo_helpers import CLASSES, no_network, synthetic_items

    root = tmp_path_factory.mktemp("yolo")
    export_yolo(synthetic_items(root / "store"), root / "export", CLASSES, seed=0)
    with no_network():
        result = train(
            root / "export" / "data.yaml",
            root / "run",
            model="yolo11n.yaml",
            epochs=1,
            imgsz=64,
            batch=8,
            device="cpu",
        )
    return Path(result.best_weights)


@pytest.mark.slow
def test_upload_model_and_detect_job(
    client: TestClient, survey: dict, session: Session, tiny_weights: Path
) -> None:
    bad = client.post(
        "/api/models",
        params={"survey_id": survey["id"]},
        content=b"not a model",
        headers={"Content-Type": "application/octet-stream"},
    )
    assert bad.status_code == 422 and "does not load" in str(bad.json()["detail"])
    uploaded = client.post(
        "/api/models",
        params={"survey_id": survey["id"], "name": "tiny"},
        content=tiny_weights.read_bytes(),
        headers={"Content-Type": "application/octet-stream"},
    )
    assert uploaded.status_code == 201, uploaded.text
    model = uploaded.json()
    assert model["names"] == ["person", "pot", "pan"]
    assert client.get("/api/models", params={"survey_id": survey["id"]}).json()["count"] == 1
    body = {"kind": "detect", "survey_id": survey["id"], "params": {"model_id": model["id"], "conf": 0.0}}
    job = wait_for(client, client.post("/api/jobs", json=body).json()["id"], timeout_s=300)
    assert job["status"] == "done", job["error"]
    assert job["done"] == 6
    n_detections = session.exec(
        select(func.count()).select_from(Box).where(Box.source == BoxSource.optical_detection)
    ).one()
    assert n_detections == job["result"]["optical_boxes"]
    # Imported labels stay; a second run replaces the detections instead of adding to them.
    again = wait_for(client, client.post("/api/jobs", json=body).json()["id"], timeout_s=300)
    session.rollback()
    assert (
        session.exec(
            select(func.count()).select_from(Box).where(Box.source == BoxSource.optical_detection)
        ).one()
        == again["result"]["optical_boxes"]
    )
    assert (
        session.exec(select(func.count()).select_from(Box).where(Box.source == BoxSource.imported)).one() == 6
    )
