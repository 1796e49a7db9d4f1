"""Hostile and broken uploads: each refused with a message naming the problem, and nothing written."""

from __future__ import annotations

import io
import struct
import zipfile
import zlib
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.config import Settings
from tests.support.bundles import make_bundle


def _zip_bytes(folder: Path, extra: list[tuple[zipfile.ZipInfo | str, bytes]] = ()) -> bytes:  # type: ignore[assignment]
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as archive:
        for path in sorted(folder.rglob("*")):
            if path.is_file():
                archive.write(path, path.relative_to(folder).as_posix())
        for info, data in extra:
            archive.writestr(info, data)
    return buf.getvalue()


def _post(client: TestClient, body: bytes, content_type: str = "application/zip"):  # type: ignore[no-untyped-def]
    return client.post("/api/surveys", content=body, headers={"Content-Type": content_type})


def _assert_nothing_written(client: TestClient, settings: Settings) -> None:
    assert client.get("/api/surveys").json()["count"] == 0
    stored = [p for p in settings.store_dir.rglob("*") if p.is_file()] if settings.store_dir.exists() else []
    staged = list(settings.staging_dir.iterdir()) if settings.staging_dir.exists() else []
    assert stored == [] and staged == [], (stored, staged)


def _png_claiming(width: int, height: int) -> bytes:
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    return b"\x89PNG\r\n\x1a\n" + struct.pack(">I", len(ihdr)) + chunk + struct.pack(">I", zlib.crc32(chunk))


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    return make_bundle(tmp_path / "bundle")


def _detail(response) -> str:  # type: ignore[no-untyped-def]
    return str(response.json()["detail"])


def test_upload_over_the_size_limit_is_413(client: TestClient, settings: Settings, folder: Path) -> None:
    settings.upload_max_bytes = 10_000
    response = _post(client, _zip_bytes(folder))
    assert response.status_code == 413 and "KNOTS_UPLOAD_MAX_BYTES" in _detail(response)
    _assert_nothing_written(client, settings)


@pytest.mark.parametrize(("entry", "words"), [("../evil.txt", ".."), ("/tmp/evil.txt", "absolute")])
def test_zip_path_traversal_is_refused(
    client: TestClient, settings: Settings, folder: Path, tmp_path: Path, entry: str, words: str
) -> None:
    info = zipfile.ZipInfo(entry)
    response = _post(client, _zip_bytes(folder, [(info, b"owned")]))
    assert response.status_code == 422 and words in _detail(response), response.text
    assert not (tmp_path / "evil.txt").exists() and not Path("/tmp/evil.txt").exists()
    _assert_nothing_written(client, settings)


def test_zip_symlink_is_refused(client: TestClient, settings: Settings, folder: Path) -> None:
    link = zipfile.ZipInfo("sonar/link.png")
    link.external_attr = 0o120777 << 16  # a symlink entry, as `zip --symlinks` writes it
    response = _post(client, _zip_bytes(folder, [(link, b"/etc/passwd")]))
    assert response.status_code == 422 and "link" in _detail(response), response.text
    _assert_nothing_written(client, settings)


def test_zip_bomb_is_refused(client: TestClient, settings: Settings, folder: Path) -> None:
    settings.unzip_max_bytes = 2_000_000
    response = _post(client, _zip_bytes(folder, [("padding.bin", b"\0" * 8_000_000)]))
    assert response.status_code == 422 and "limit" in _detail(response), response.text
    _assert_nothing_written(client, settings)


def test_image_claiming_huge_dimensions_is_refused_undecoded(
    client: TestClient, settings: Settings, folder: Path
) -> None:
    # 40 gigapixels: decoding would need 40 GB; the header alone must refuse it.
    (folder / "sonar" / "s_0001.png").write_bytes(_png_claiming(200_000, 200_000) + b"\0" * 64)
    (folder / "optical" / "o_0003.png").write_bytes(_png_claiming(200_000, 200_000) + b"\0" * 64)
    response = _post(client, _zip_bytes(folder))
    assert response.status_code == 422, response.text
    problems = {p["file"]: p["message"] for p in response.json()["detail"]}
    assert "200000" in problems["sonar/s_0001.png"] and "200000" in problems["optical/o_0003.png"], problems
    _assert_nothing_written(client, settings)


def test_truncated_image_is_refused(client: TestClient, settings: Settings, folder: Path) -> None:
    frame = folder / "optical" / "o_0002.png"
    frame.write_bytes(frame.read_bytes()[: frame.stat().st_size // 2])
    response = _post(client, _zip_bytes(folder))
    assert response.status_code == 422 and "o_0002.png" in _detail(response), response.text
    _assert_nothing_written(client, settings)


def test_truncated_zip_and_non_zip_are_refused(client: TestClient, settings: Settings, folder: Path) -> None:
    body = _zip_bytes(folder)
    truncated = _post(client, body[: len(body) // 2])
    assert truncated.status_code == 422 and "zip" in _detail(truncated).lower()
    assert _post(client, b"definitely not a zip").status_code == 422
    _assert_nothing_written(client, settings)


def test_wrong_content_type_is_415(client: TestClient, settings: Settings, folder: Path) -> None:
    response = _post(client, _zip_bytes(folder), content_type="text/plain")
    assert response.status_code == 415 and "Content-Type" in _detail(response)
    _assert_nothing_written(client, settings)
