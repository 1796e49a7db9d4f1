"""A bundle whose sonar is a Gemini .glf and whose optical is a video ingests, pairs and auto-labels
through the server like the same bundle as PNGs."""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.config import Settings, get_settings
from app.core.geometry import bearing_table_deg
from app.web.main import create_app
from tests.support.bundles import FOV_DEG, N_BEAMS, N_RANGES, RANGE_MAX_M, make_bundle, zip_folder

from .writers import GlfPing, write_glf

pytestmark = pytest.mark.slow
EPOCH_SHIFT_S = 1.7e9  # the tiny bundle's clock starts at 100 s; move it into this century
GLF_TO_UNIX_S = 315_532_800


@pytest.fixture
def client(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[TestClient]:
    monkeypatch.setenv("KNOTS_DATA_DIR", str(tmp_path / "data"))
    monkeypatch.setenv("KNOTS_WORKERS", "1")
    monkeypatch.setenv("KNOTS_AUTH", "0")  # in-process, without login
    get_settings.cache_clear()
    settings: Settings = get_settings()
    app = create_app(settings, run_jobs=True)
    app.dependency_overrides[get_settings] = lambda: settings
    # A loopback client with the run's token, as the pages send it (docs/security.md, without login).
    with TestClient(app, base_url="http://127.0.0.1") as test_client:
        test_client.headers["X-CSRF-Token"] = app.state.local_token
        yield test_client
    get_settings.cache_clear()


def _rows(path: Path) -> list[tuple[str, float]]:
    with path.open() as fh:
        return [(r["file"], float(r["timestamp"])) for r in csv.DictReader(fh)]


def to_native(root: Path) -> Path:
    """Replace the bundle's PNG frames by a .glf log and an .avi video holding the same frames."""
    sonar_rows = _rows(root / "sonar" / "frames.csv")
    bearings = bearing_table_deg(FOV_DEG, N_BEAMS, "uniform")
    sos_m_s = 1500.0
    # One range line per row, row 0 at 0 m and the last at RANGE_MAX_M.
    modulation_hz = round(sos_m_s * (N_RANGES - 1) / (2 * RANGE_MAX_M))
    pings = [
        GlfPing(
            cv2.imread(str(root / "sonar" / name), cv2.IMREAD_UNCHANGED),
            bearings,
            t + EPOCH_SHIFT_S - GLF_TO_UNIX_S,
            sos_m_s=sos_m_s,
            modulation_frequency_hz=modulation_hz,
        )
        for name, t in sonar_rows
    ]
    write_glf(root / "sonar" / "run.glf", pings)
    optical_rows = _rows(root / "optical" / "frames.csv")
    first = cv2.imread(str(root / "optical" / optical_rows[0][0]))
    writer = cv2.VideoWriter(
        str(root / "optical" / "cam.avi"),
        cv2.VideoWriter_fourcc(*"MJPG"),
        10.0,
        (first.shape[1], first.shape[0]),
    )
    for name, _ in optical_rows:
        writer.write(cv2.imread(str(root / "optical" / name)))
    writer.release()
    assert np.allclose(np.diff([t for _, t in optical_rows]), 0.1)
    (root / "optical" / "video.json").write_text(
        json.dumps({"start_time_s": optical_rows[0][1] + EPOCH_SHIFT_S, "fps": 10})
    )
    # Labels follow the converted frames' names: <log or video stem>_<n>.
    for i, (name, _) in enumerate(optical_rows):
        label = root / "labels" / "optical" / f"{Path(name).stem}.txt"
        if label.exists():
            label.rename(label.with_name(f"cam_{i:06d}.txt"))
    for i, (name, _) in enumerate(sonar_rows):
        label = root / "labels" / "sonar" / f"{Path(name).stem}.txt"
        if label.exists():
            label.rename(label.with_name(f"run_{i:06d}.txt"))
    for folder in ("sonar", "optical"):
        for path in (root / folder).iterdir():
            if path.suffix in (".png", ".csv"):
                path.unlink()
    (root / "sonar.json").unlink()
    return root


def _wait(client: TestClient, job_id: int, timeout_s: float = 120) -> dict:  # type: ignore[type-arg]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        job = client.get(f"/api/jobs/{job_id}").json()
        if job["status"] in ("done", "failed", "cancelled"):
            return job
        time.sleep(0.2)
    raise AssertionError(f"job {job_id} did not finish")


def test_native_bundle_ingests_pairs_and_autolabels_like_pngs(client: TestClient, tmp_path: Path) -> None:
    native = to_native(make_bundle(tmp_path / "native"))
    png = make_bundle(tmp_path / "png")
    surveys = {}
    for kind, folder in (("png", png), ("native", native)):
        archive = zip_folder(folder, tmp_path / f"{kind}.zip")
        response = client.post(
            "/api/surveys", content=archive.read_bytes(), headers={"Content-Type": "application/zip"}
        )
        assert response.status_code == 201, response.text
        surveys[kind] = response.json()
    native_survey, png_survey = surveys["native"], surveys["png"]
    assert native_survey["counts"] == png_survey["counts"]
    assert native_survey["sensor"]["sonar"]["model"] == "Gemini 720is"
    assert native_survey["sensor"]["optical"]["n_frames"] == 6
    for kind in ("png", "native"):
        body = {"kind": "autolabel", "survey_id": surveys[kind]["id"], "params": {"preset": "default"}}
        job = _wait(client, client.post("/api/jobs", json=body).json()["id"])
        assert job["status"] == "done", job["error"]
        surveys[kind] = client.get(f"/api/surveys/{surveys[kind]['id']}").json()
    assert surveys["native"]["counts"]["auto_boxes"] == surveys["png"]["counts"]["auto_boxes"] == 6
