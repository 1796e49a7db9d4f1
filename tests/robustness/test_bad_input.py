"""Odd input a careless user (or a fuzzer) sends: each answered with a 4xx naming what to fix, never a
500 or a traceback, and nothing half-written left behind."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.config import Settings
from tests.support.bundles import make_bundle

DEEP = 100_000  # far past Python's recursion limit


def _zip_bytes(folder: Path) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as archive:
        for path in sorted(folder.rglob("*")):
            if path.is_file():
                archive.write(path, path.relative_to(folder).as_posix())
    return buf.getvalue()


def corrupt_deflate(body: bytes, entry: str) -> bytes:
    """The zip with `entry`'s compressed data overwritten by bytes no deflate stream starts with."""
    with zipfile.ZipFile(io.BytesIO(body)) as archive:
        info = archive.getinfo(entry)
    header_len = 30 + len(info.filename.encode()) + len(info.extra)
    start = info.header_offset + header_len
    data = bytearray(body)
    data[start : start + min(info.compress_size, 64)] = b"\xff" * min(info.compress_size, 64)
    return bytes(data)


def _post_zip(client: TestClient, body: bytes):  # type: ignore[no-untyped-def]
    return client.post("/api/surveys", content=body, headers={"Content-Type": "application/zip"})


def _nothing_written(client: TestClient, settings: Settings) -> None:
    assert client.get("/api/surveys").json()["count"] == 0
    staged = list(settings.staging_dir.iterdir()) if settings.staging_dir.exists() else []
    assert staged == []


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    return make_bundle(tmp_path / "bundle")


def test_corrupt_deflate_stream_is_422_naming_the_entry(
    client: TestClient, settings: Settings, folder: Path
) -> None:
    body = corrupt_deflate(_zip_bytes(folder), "sonar/s_0001.png")
    response = _post_zip(client, body)
    assert response.status_code == 422, response.text
    detail = str(response.json()["detail"])
    assert "sonar/s_0001.png" in detail and "corrupt" in detail, detail
    _nothing_written(client, settings)


def test_frames_csv_field_over_128_kib_is_422_naming_the_line(
    client: TestClient, settings: Settings, folder: Path
) -> None:
    csv_path = folder / "sonar" / "frames.csv"
    csv_path.write_text(csv_path.read_text() + '"' + "x" * (200 * 1024) + '",1.0\n')
    response = _post_zip(client, _zip_bytes(folder))
    assert response.status_code == 422, response.text
    problems = response.json()["detail"]
    located = [p for p in problems if p["file"] == "sonar/frames.csv"]
    assert located and located[0]["line"] == 9 and "too long" in located[0]["message"], problems
    _nothing_written(client, settings)


def test_deeply_nested_sonar_json_is_422(client: TestClient, settings: Settings, folder: Path) -> None:
    (folder / "sonar.json").write_text("[" * DEEP + "]" * DEEP)
    response = _post_zip(client, _zip_bytes(folder))
    assert response.status_code == 422, response.text
    problems = response.json()["detail"]
    assert any(p["file"] == "sonar.json" and "nested" in p["message"] for p in problems), problems
    _nothing_written(client, settings)


@pytest.mark.parametrize("fmt", ["labelstudio", "coco"])
def test_deeply_nested_import_json_is_422(client: TestClient, survey: dict, fmt: str) -> None:  # type: ignore[type-arg]
    body = ("[" * DEEP + "]" * DEEP).encode() if fmt == "labelstudio" else (
        '{"images": [], "annotations": ' + "[" * DEEP + "]" * DEEP + "}"
    ).encode()
    response = client.post(
        f"/api/surveys/{survey['id']}/import",
        params={"format": fmt},
        content=body,
        headers={"Content-Type": "application/octet-stream"},
    )
    assert response.status_code == 422, response.text
    assert "nested" in str(response.json()["detail"]), response.text


def test_train_job_with_a_text_group_gap_is_422_naming_the_field(client: TestClient, survey: dict) -> None:  # type: ignore[type-arg]
    for value in ("two seconds", [1], {"s": 2}, None, -1, "nan"):
        response = client.post(
            "/api/jobs", json={"kind": "train", "survey_id": survey["id"], "params": {"group_gap_s": value}}
        )
        assert response.status_code == 422, (value, response.text)
        assert "group_gap_s" in json.dumps(response.json()["detail"]), (value, response.text)
    assert client.get("/api/jobs").json()["count"] == 0
