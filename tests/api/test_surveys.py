"""Uploading survey bundles: success, every problem listed, limits, and nothing left behind on failure."""

from __future__ import annotations

import zipfile
from pathlib import Path

import cv2
import numpy as np
from fastapi.testclient import TestClient
from sqlmodel import Session, func, select

from app.config import Settings
from app.models import Box, Pair, SonarFrame, Survey
from tests.api.conftest import upload
from tests.support.bundles import make_bundle, zip_folder


def _store_files(settings: Settings) -> list[Path]:
    return [p for p in settings.store_dir.rglob("*") if p.is_file()]


def _assert_nothing_left(session: Session, settings: Settings) -> None:
    assert session.exec(select(func.count()).select_from(Survey)).one() == 0
    assert session.exec(select(func.count()).select_from(SonarFrame)).one() == 0
    assert _store_files(settings) == []
    assert [p for p in settings.staging_dir.iterdir()] == []


def test_upload_creates_survey_with_pairs_and_counts(
    client: TestClient, bundle_zip: Path, settings: Settings
) -> None:
    response = upload(client, bundle_zip, name="harbour day 1")
    assert response.status_code == 201, response.text
    survey = response.json()
    assert survey["name"] == "harbour day 1"
    assert survey["classes"] == ["person", "pot", "pan"]
    counts = survey["counts"]
    assert counts["pairs"] == 6 and counts["sonar_frames"] == 7 and counts["unpaired_sonar"] == 1
    assert counts["optical_boxes"] == 6 and counts["manual_boxes"] == 3 and counts["auto_boxes"] == 0
    assert abs(survey["mean_gap_s"] - 0.01) < 1e-6
    assert len(survey["sonar"]["bearings_deg"]) == 64 and survey["sonar"]["n_ranges"] == 200
    # 13 distinct images in the store (7 sonar + 6 optical), none left in staging.
    assert len(_store_files(settings)) == 13
    assert list(settings.staging_dir.iterdir()) == []
    listed = client.get("/api/surveys").json()
    assert listed["count"] == 1 and listed["data"][0]["id"] == survey["id"]


def test_upload_multipart_field(client: TestClient, bundle_zip: Path) -> None:
    response = client.post(
        "/api/surveys", files={"file": ("survey.zip", bundle_zip.read_bytes(), "application/zip")}
    )
    assert response.status_code == 201, response.text


def test_upload_lists_every_problem_and_leaves_nothing(
    client: TestClient, tmp_path: Path, session: Session, settings: Settings
) -> None:
    folder = make_bundle(tmp_path / "bad")
    cv2.imwrite(str(folder / "sonar" / "s_0001.png"), np.zeros((50, 30), np.uint8))  # wrong geometry
    (folder / "sonar" / "s_0002.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 40)  # truncated
    (folder / "labels/optical/o_0003.txt").write_text("7 0.5 0.5 0.1 0.1\n")  # unknown class id
    with (folder / "optical/frames.csv").open("a") as handle:
        handle.write("o_0000.png,not-a-time\n")
    response = upload(client, zip_folder(folder, tmp_path / "bad.zip"))
    assert response.status_code == 422
    problems = response.json()["detail"]
    files = {p["file"] for p in problems}
    assert {
        "sonar/s_0001.png",
        "sonar/s_0002.png",
        "labels/optical/o_0003.txt",
        "optical/frames.csv",
    } <= files
    assert any(p["line"] == 8 and p["field"] == "timestamp" for p in problems)
    _assert_nothing_left(session, settings)


def test_upload_past_size_limit_is_413(
    client: TestClient, bundle_zip: Path, settings: Settings, session: Session
) -> None:
    settings.upload_max_bytes = 1000
    response = upload(client, bundle_zip)
    assert response.status_code == 413
    assert "KNOTS_UPLOAD_MAX_BYTES" in response.json()["detail"]
    _assert_nothing_left(session, settings)


def test_zip_with_parent_path_is_refused(
    client: TestClient, tmp_path: Path, session: Session, settings: Settings
) -> None:
    evil = tmp_path / "evil.zip"
    with zipfile.ZipFile(evil, "w") as archive:
        archive.writestr("../outside.txt", "x")
        archive.writestr("survey.json", "{}")
    response = upload(client, evil)
    assert response.status_code == 422
    assert "outside the archive" in str(response.json()["detail"])
    assert not (settings.data_dir.parent / "outside.txt").exists()
    _assert_nothing_left(session, settings)


def test_not_a_zip_and_wrong_content_type(client: TestClient) -> None:
    response = client.post("/api/surveys", content=b"hello", headers={"Content-Type": "application/zip"})
    assert response.status_code == 422
    assert "zip" in str(response.json()["detail"])
    response = client.post("/api/surveys", content=b"hello", headers={"Content-Type": "text/plain"})
    assert response.status_code == 415


def test_delete_survey_removes_rows_and_unshared_images(
    client: TestClient, survey: dict, session: Session, settings: Settings
) -> None:
    assert client.delete(f"/api/surveys/{survey['id']}").status_code == 204
    assert client.get(f"/api/surveys/{survey['id']}").status_code == 404
    assert session.exec(select(func.count()).select_from(Pair)).one() == 0
    assert session.exec(select(func.count()).select_from(Box)).one() == 0
    assert _store_files(settings) == []


def test_same_images_twice_are_stored_once(client: TestClient, bundle_zip: Path, settings: Settings) -> None:
    first = upload(client, bundle_zip).json()
    second = upload(client, bundle_zip).json()
    assert first["id"] != second["id"]
    assert len(_store_files(settings)) == 13
    client.delete(f"/api/surveys/{first['id']}")
    # The second survey still shows its frames.
    pair_id = client.get(f"/api/surveys/{second['id']}/pairs").json()["data"][0]["id"]
    assert client.get(f"/api/pairs/{pair_id}/image/sonar").status_code == 200


def test_damaged_frames_with_good_headers_are_refused(client: TestClient, tmp_path: Path, session: Session,
                                                      settings: Settings) -> None:
    folder = make_bundle(tmp_path / "damaged")
    sonar = folder / "sonar" / "s_0003.png"
    data = bytearray(sonar.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped byte inside the pixel data
    sonar.write_bytes(bytes(data))
    cut = folder / "sonar" / "s_0004.png"
    cut.write_bytes(cut.read_bytes()[:-200])  # truncated, header intact
    response = upload(client, zip_folder(folder, tmp_path / "damaged.zip"))
    assert response.status_code == 422
    by_file = {p["file"]: p["message"] for p in response.json()["detail"]}
    assert "CRC" in by_file["sonar/s_0003.png"] and "truncated" in by_file["sonar/s_0004.png"]
    _assert_nothing_left(session, settings)



def _png_with_pixels(png: bytes, pixels: bytes) -> bytes:
    """The same PNG header with another (compressed) pixel stream, every chunk CRC correct."""
    import struct
    import zlib

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    ihdr = png[8 : 8 + 25]
    return png[:8] + ihdr + chunk(b"IDAT", pixels) + chunk(b"IEND", b"")


def test_pixel_streams_that_do_not_decode_are_refused_despite_good_crcs(
    client: TestClient, tmp_path: Path, session: Session, settings: Settings
) -> None:
    import zlib

    folder = make_bundle(tmp_path / "badpixels")
    short, broken = folder / "sonar" / "s_0002.png", folder / "sonar" / "s_0005.png"
    good = short.read_bytes()
    raw = zlib.decompress(b"".join(_idat_chunks(good)))
    # A writer that lost the last rows, and one whose deflate stream is garbage: CRCs recomputed.
    short.write_bytes(_png_with_pixels(good, zlib.compress(raw[: len(raw) // 2])))
    stream = bytearray(zlib.compress(raw))
    stream[len(stream) // 2 :] = bytes(len(stream) - len(stream) // 2)
    broken.write_bytes(_png_with_pixels(broken.read_bytes(), bytes(stream)))
    response = upload(client, zip_folder(folder, tmp_path / "badpixels.zip"))
    assert response.status_code == 422
    by_file = {p["file"]: p["message"] for p in response.json()["detail"]}
    assert "needs" in by_file["sonar/s_0002.png"], by_file
    assert "pixel data" in by_file["sonar/s_0005.png"], by_file
    _assert_nothing_left(session, settings)


def _idat_chunks(png: bytes) -> list[bytes]:
    import struct

    pos, out = 8, []
    while pos < len(png):
        (length,) = struct.unpack(">I", png[pos : pos + 4])
        if png[pos + 4 : pos + 8] == b"IDAT":
            out.append(png[pos + 8 : pos + 8 + length])
        pos += 12 + length
    return out


def test_a_new_survey_that_reuses_a_deleted_id_gets_its_own_sonar_grid(
    client: TestClient, settings: Settings, tmp_path: Path
) -> None:
    import json

    box = {"modality": "sonar", "cls": "pot", "x0": 10, "y0": 100, "x1": 20, "y1": 108}

    def first_pair_range_m(survey_id: int) -> tuple[float, list[float]]:
        pair_id = client.get(f"/api/surveys/{survey_id}/pairs").json()["data"][0]["id"]
        grid = client.get(f"/api/pairs/{pair_id}").json()["sonar"]["geometry"]
        return grid["range_max_m"], client.post(f"/api/pairs/{pair_id}/boxes", json=box).json()["range_m"]

    first = upload(client, zip_folder(make_bundle(tmp_path / "near"), tmp_path / "near.zip")).json()
    near_max_m, near_box_m = first_pair_range_m(first["id"])
    assert near_max_m == 10.0
    assert client.delete(f"/api/surveys/{first['id']}").status_code == 204
    # The same frames, seen by a sonar set to twice the range.
    far = make_bundle(tmp_path / "far")
    spec = json.loads((far / "sonar.json").read_text())
    (far / "sonar.json").write_text(json.dumps(spec | {"range_max_m": 20.0}))
    second = upload(client, zip_folder(far, tmp_path / "far.zip")).json()
    if settings.db_url.startswith("sqlite"):
        assert second["id"] == first["id"]  # SQLite hands the freed id out again (PostgreSQL never does)
    far_max_m, far_box_m = first_pair_range_m(second["id"])
    assert far_max_m == 20.0
    assert far_box_m == [2 * v for v in near_box_m]
