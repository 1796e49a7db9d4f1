"""Survey bundles: loading, validation that reports every problem, and safe zip extraction."""

from __future__ import annotations

import json
import stat
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.core.bundle import load_bundle, pair_bundle, safe_extract_zip
from app.core.errors import InputError

CLASSES = ["person", "pot", "pan"]


def write_bundle(root: Path, *, n_sonar: int = 3, n_optical: int = 5) -> Path:
    """A tiny valid bundle: 64-beam x 100-range sonar, 160x120 optical, one object."""
    (root / "sonar").mkdir(parents=True)
    (root / "optical").mkdir()
    (root / "labels" / "optical").mkdir(parents=True)
    (root / "truth" / "sonar").mkdir(parents=True)
    (root / "survey.json").write_text(json.dumps({"name": "tiny", "classes": CLASSES}))
    (root / "camera.json").write_text(
        json.dumps(
            {
                "width": 160,
                "height": 120,
                "fx": 100.0,
                "fy": 100.0,
                "cx": 80.0,
                "cy": 60.0,
                "dist": [0, 0, 0, 0, 0],
            }
        )
    )
    (root / "sonar.json").write_text(
        json.dumps(
            {"range_min_m": 0.0, "range_max_m": 10.0, "fov_deg": 60, "n_beams": 64, "spacing": "uniform"}
        )
    )
    rng = np.random.default_rng(0)
    lines = ["file,timestamp"]
    for i in range(n_sonar):
        image = np.clip(rng.normal(10, 2, (100, 64)), 0, 255).astype(np.uint8)
        image[50:60, 30:34] = 200
        cv2.imwrite(str(root / "sonar" / f"s{i}.png"), image)
        lines.append(f"s{i}.png,{i * 0.1:.3f}")
        (root / "truth" / "sonar" / f"s{i}.txt").write_text("1 0.5 0.55 0.0625 0.1\n")
    (root / "sonar" / "frames.csv").write_text("\n".join(lines) + "\n")
    lines = ["file,timestamp"]
    for i in range(n_optical):
        cv2.imwrite(str(root / "optical" / f"o{i}.jpg"), np.full((120, 160, 3), 90, np.uint8))
        lines.append(f"o{i}.jpg,{i * 0.05 + 0.01:.3f}")
        (root / "labels" / "optical" / f"o{i}.txt").write_text("1 0.5 0.5 0.1 0.1 0.9\n")
    (root / "optical" / "frames.csv").write_text("\n".join(lines) + "\n")
    return root


def _problems(path: Path) -> list[str]:
    with pytest.raises(InputError) as info:
        load_bundle(path)
    return [str(p) for p in info.value.problems]


def test_a_valid_bundle_loads_with_its_frames_geometry_and_labels(tmp_path: Path) -> None:
    bundle = load_bundle(write_bundle(tmp_path / "b"))
    assert bundle.name == "tiny" and bundle.classes == CLASSES
    assert bundle.sonar_shape == (100, 64) and bundle.optical_size == (160, 120)
    assert bundle.geometry().shape == (100, 64)
    rec = bundle.sonar_frames[1]
    assert bundle.read_sonar(rec).shape == (100, 64)
    assert bundle.read_optical(bundle.optical_frames[0]).shape == (120, 160, 3)
    truth = bundle.truth_sonar_boxes(rec)
    assert truth and truth[0].label == "pot" and truth[0].xyxy == pytest.approx((30.0, 50.0, 34.0, 60.0))
    assert bundle.manual_sonar_boxes(rec) is None
    optical = bundle.optical_boxes(bundle.optical_frames[0])
    assert optical and optical[0].score == pytest.approx(0.9)
    pairing = pair_bundle(bundle)
    assert pairing.optical_index.tolist() == [0, 2, 4]


def test_every_problem_is_reported_with_file_line_and_field(tmp_path: Path) -> None:
    root = write_bundle(tmp_path / "b")
    (root / "sonar.json").write_text('{"range_max_m": 10, "fov_deg": 60, "n_beams": 64,')
    (root / "sonar" / "frames.csv").write_text("file,timestamp\ns0.png,abc\ns1.png,0.1\nmissing.png,0.3\n")
    (root / "labels" / "optical" / "o1.txt").write_text("7 0.5 0.5 0.1 0.1\n1 nan 0.5 0.1 0.1\n")
    (root / "truth" / "sonar" / "s1.txt").write_text("1 0.5 0.5 0.1 -0.1\n")
    problems = _problems(root)
    text = "\n".join(problems)
    assert "sonar.json:1: malformed JSON" in text
    assert "sonar/frames.csv:2 [timestamp]" in text
    assert "sonar/frames.csv:4 [file]" in text
    assert "labels/optical/o1.txt:1: unknown class id 7" in text
    assert "labels/optical/o1.txt:2" in text


def test_an_image_whose_size_disagrees_with_sonar_json_is_named(tmp_path: Path) -> None:
    root = write_bundle(tmp_path / "b")
    cv2.imwrite(str(root / "sonar" / "s1.png"), np.zeros((100, 60), np.uint8))
    assert any("sonar/s1.png" in p and "declares 64 beams" in p for p in _problems(root))


def test_a_16_bit_sonar_frame_is_refused(tmp_path: Path) -> None:
    root = write_bundle(tmp_path / "b")
    cv2.imwrite(str(root / "sonar" / "s2.png"), np.zeros((100, 64), np.uint16))
    assert any("sonar/s2.png" in p and "16-bit" in p for p in _problems(root))


def test_a_truncated_image_is_reported_when_read(tmp_path: Path) -> None:
    root = write_bundle(tmp_path / "b")
    bundle = load_bundle(root)
    data = (root / "sonar" / "s0.png").read_bytes()
    (root / "sonar" / "s0.png").write_bytes(data[: len(data) // 3])
    with pytest.raises(InputError, match="sonar/s0.png"):
        bundle.read_sonar(bundle.sonar_frames[0])


def test_missing_files_are_listed(tmp_path: Path) -> None:
    root = write_bundle(tmp_path / "b")
    (root / "camera.json").unlink()
    (root / "optical" / "frames.csv").unlink()
    problems = "\n".join(_problems(root))
    assert "camera.json: missing" in problems
    assert "optical/frames.csv: missing" in problems


def test_a_zipped_folder_loads_like_the_folder(tmp_path: Path) -> None:
    root = write_bundle(tmp_path / "b")
    archive = tmp_path / "b.zip"
    with zipfile.ZipFile(archive, "w") as zf:
        for path in root.rglob("*"):
            zf.write(path, Path("survey") / path.relative_to(root))
    bundle = load_bundle(archive)
    assert len(bundle.sonar_frames) == 3
    assert bundle.read_sonar(bundle.sonar_frames[0]).shape == (100, 64)


def _zip(path: Path, entries: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, data in entries.items():
            zf.writestr(name, data)
    return path


@pytest.mark.parametrize(
    ("name", "needle"),
    [
        ("../evil.txt", "'..'"),
        ("/etc/evil.txt", "absolute"),
        ("C:/evil.txt", "absolute"),
        ("a/../../x", "'..'"),
    ],
)
def test_zip_entries_leaving_the_folder_are_refused(tmp_path: Path, name: str, needle: str) -> None:
    archive = _zip(tmp_path / "bad.zip", {"ok.txt": b"fine", name: b"x"})
    dest = tmp_path / "out"
    with pytest.raises(InputError, match=needle):
        safe_extract_zip(archive, dest, max_total_bytes=10_000)
    assert not dest.exists()
    assert [p.name for p in tmp_path.iterdir()] == ["bad.zip"]


def test_zip_symlinks_are_refused(tmp_path: Path) -> None:
    archive = tmp_path / "link.zip"
    with zipfile.ZipFile(archive, "w") as zf:
        info = zipfile.ZipInfo("link")
        info.external_attr = (stat.S_IFLNK | 0o777) << 16
        zf.writestr(info, "/etc/passwd")
    with pytest.raises(InputError, match="symbolic link"):
        safe_extract_zip(archive, tmp_path / "out", max_total_bytes=10_000)


def test_zip_bombs_are_refused_by_declared_and_by_actual_size(tmp_path: Path) -> None:
    archive = _zip(tmp_path / "bomb.zip", {"zeros.bin": bytes(5_000_000)})
    with pytest.raises(InputError, match="limit"):
        safe_extract_zip(archive, tmp_path / "out", max_total_bytes=1_000_000)
    # A forged header declaring a tiny size: the real bytes are counted while extracting.
    forged = tmp_path / "forged.zip"
    data = bytearray(archive.read_bytes())
    with zipfile.ZipFile(archive) as zf:
        info = zf.infolist()[0]
    for offset in (info.header_offset + 22, data.rfind(b"PK\x01\x02") + 24):
        data[offset : offset + 4] = (10).to_bytes(4, "little")
    forged.write_bytes(bytes(data))
    with pytest.raises(InputError):
        safe_extract_zip(forged, tmp_path / "out2", max_total_bytes=1_000_000)
    assert not (tmp_path / "out").exists() and not (tmp_path / "out2").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bomb.zip", "forged.zip"]


def test_too_many_entries_are_refused(tmp_path: Path) -> None:
    archive = _zip(tmp_path / "many.zip", {f"f{i}.txt": b"x" for i in range(20)})
    with pytest.raises(InputError, match="entries"):
        safe_extract_zip(archive, tmp_path / "out", max_total_bytes=10_000, max_files=10)


def test_not_a_zip_is_a_clear_error(tmp_path: Path) -> None:
    fake = tmp_path / "fake.zip"
    fake.write_bytes(b"hello")
    with pytest.raises(InputError, match="not a readable zip"):
        load_bundle(fake)
