"""Native recordings in a bundle become frames + frames.csv + sonar.json, through one mechanism."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from app.cli import cli
from app.core.errors import InputError
from app.core.formats.convert import expand_native_sources, has_native_sources, stage_native_bundle
from app.core.formats.video import read_timestamps_csv, read_video
from app.core.geometry import SonarSpec

from .writers import GlfPing, sine_bearings_deg, sonar_like_image, write_glf

T0_1980 = 1.4e9


def _glf(path: Path, n: int = 4, n_ranges: int = 80, n_beams: int = 48, **kw) -> list[GlfPing]:
    bearings = sine_bearings_deg(n_beams, 120.0)
    pings = [
        GlfPing(sonar_like_image(n_ranges, n_beams, seed=i), bearings, T0_1980 + i * 0.1) for i in range(n)
    ]
    write_glf(path, pings, **kw)
    return pings


def _video(path: Path, n: int = 6, size: tuple[int, int] = (64, 48)) -> list[np.ndarray]:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 20.0, size)
    frames = []
    for i in range(n):
        image = np.full((size[1], size[0], 3), 30 * i, np.uint8)
        writer.write(image)
        frames.append(image)
    writer.release()
    return frames


def _bundle(root: Path) -> Path:
    (root / "sonar").mkdir(parents=True)
    (root / "optical").mkdir()
    (root / "survey.json").write_text(json.dumps({"name": "native", "classes": ["pot"], "timezone": "UTC"}))
    (root / "camera.json").write_text(
        json.dumps(
            {
                "width": 64,
                "height": 48,
                "fx": 40.0,
                "fy": 40.0,
                "cx": 32.0,
                "cy": 24.0,
                "dist": [0, 0, 0, 0, 0],
            }
        )
    )
    (root / "sonar.json").write_text(
        json.dumps({"range_max_m": 1.0, "fov_deg": 90, "n_beams": 4, "yaw_offset_deg": 1.5})
    )
    return root


def _csv(path: Path) -> list[tuple[str, float]]:
    with path.open() as fh:
        return [(row["file"], float(row["timestamp"])) for row in csv.DictReader(fh)]


def test_expand_converts_glf_and_video_in_place(tmp_path: Path) -> None:
    root = _bundle(tmp_path / "b")
    pings = _glf(root / "sonar" / "log.glf")
    _video(root / "optical" / "cam.avi")
    (root / "optical" / "video.json").write_text(json.dumps({"start_time_s": 1_715_000_000.0, "fps": 20}))
    assert has_native_sources(root)
    sensor = expand_native_sources(root)
    assert not has_native_sources(root)
    rows = _csv(root / "sonar" / "frames.csv")
    assert [name for name, _ in rows] == [f"log_{i:06d}.png" for i in range(4)]
    for ping, (name, _) in zip(pings, rows, strict=True):
        np.testing.assert_array_equal(
            cv2.imread(str(root / "sonar" / name), cv2.IMREAD_UNCHANGED), ping.image
        )
    spec = SonarSpec.load(root / "sonar.json")
    np.testing.assert_allclose(spec.bearings_deg, pings[0].bearings_deg, atol=1e-8)
    assert spec.n_ranges == 80 and spec.yaw_offset_deg == 1.5  # the user's mounting offset is kept
    assert sensor["sonar"]["model"] == "Gemini 720is" and sensor["sonar"]["n_frames"] == 4
    assert sensor["sonar"]["bearings_uniform"] is False
    assert json.loads((root / "sensor.json").read_text()) == json.loads(json.dumps(sensor))
    optical = _csv(root / "optical" / "frames.csv")
    assert len(optical) == 6 and optical[1][1] - optical[0][1] == pytest.approx(0.05)
    assert optical[0][1] == 1_715_000_000.0
    assert not list(root.rglob(".converting-*"))


def test_bearing_table_change_is_resampled_onto_the_first_grid(tmp_path: Path) -> None:
    log = tmp_path / "b" / "sonar" / "x.glf"
    root = _bundle(tmp_path / "b")
    bearings = sine_bearings_deg(48, 120.0)
    image = np.tile(np.arange(48, dtype=np.uint8) * 5, (80, 1))
    narrow = sine_bearings_deg(48, 60.0)
    narrow_image = np.tile(np.interp(narrow, bearings, np.arange(48) * 5.0).round().astype(np.uint8), (80, 1))
    write_glf(log, [GlfPing(image, bearings, T0_1980), GlfPing(narrow_image, narrow, T0_1980 + 1)])
    sensor = expand_native_sources(root)
    assert sensor["sonar"]["resampled_frames"] == 1
    second = cv2.imread(str(root / "sonar" / "x_000001.png"), cv2.IMREAD_UNCHANGED)
    inside = np.abs(bearings) <= narrow[-1]
    assert np.abs(second[:, inside].astype(int) - image[:, inside]).max() <= 1
    assert np.all(second[:, ~inside] == 0)


def test_truncated_log_keeps_frames_and_warns(tmp_path: Path) -> None:
    root = _bundle(tmp_path / "b")
    _glf(root / "sonar" / "cut.glf", n=3, truncate_last=200)
    sensor = expand_native_sources(root)
    assert sensor["sonar"]["n_frames"] == 2
    assert "offset" in sensor["sonar"]["warnings"][0]


def test_video_without_timing_is_refused_and_nothing_left_behind(tmp_path: Path) -> None:
    root = _bundle(tmp_path / "b")
    _video(root / "optical" / "cam.avi")
    with pytest.raises(InputError, match="video.json"):
        expand_native_sources(root)
    assert sorted(p.name for p in (root / "optical").iterdir()) == ["cam.avi"]


def test_video_timestamps_csv(tmp_path: Path) -> None:
    video = tmp_path / "cam.avi"
    frames = _video(video, n=4)
    stamps = tmp_path / "timestamps.csv"
    stamps.write_text("frame,timestamp\n0,10.0\n1,10.04\n2,10.11\n3,10.15\n")
    got = list(read_video(video, timestamps=read_timestamps_csv(stamps)))
    assert [f.timestamp_s for f in got] == [10.0, 10.04, 10.11, 10.15]
    assert np.abs(got[2].image.astype(int) - frames[2]).max() < 8  # MJPG is lossy
    stamps.write_text("timestamp\n1\n2\n")
    with pytest.raises(InputError, match="more frames than the 2 timestamps"):
        list(read_video(video, timestamps=read_timestamps_csv(stamps)))
    stamps.write_text("timestamp\n1\nsoon\n")
    with pytest.raises(InputError, match="timestamps.csv:3"):
        read_timestamps_csv(stamps)


def test_staging_never_writes_the_users_folder(tmp_path: Path) -> None:
    root = _bundle(tmp_path / "user")
    _glf(root / "sonar" / "log.glf")
    before = sorted(str(p.relative_to(root)) for p in root.rglob("*"))
    tmp, staged = stage_native_bundle(root)
    try:
        assert sorted(str(p.relative_to(root)) for p in root.rglob("*")) == before
        assert (staged / "sonar" / "frames.csv").is_file() and (staged / "sonar" / "log_000003.png").is_file()
        assert not any(p.is_symlink() for p in staged.rglob("*"))
    finally:
        tmp.cleanup()


def test_cli_convert_writes_a_bundle_and_reports_bad_input(tmp_path: Path) -> None:
    log = tmp_path / "run.glf"
    _glf(log, n=3)
    out = tmp_path / "bundle"
    runner = CliRunner()
    result = runner.invoke(cli, ["convert", str(log), "--out", str(out), "--timezone", "Europe/London"])
    assert result.exit_code == 0, result.output
    assert len(_csv(out / "sonar" / "frames.csv")) == 3
    assert json.loads((out / "sensor.json").read_text())["sonar"]["timezone"] == "Europe/London"
    again = runner.invoke(cli, ["convert", str(log), "--out", str(out)])
    assert again.exit_code == 2 and "--force" in again.output
    assert runner.invoke(cli, ["convert", str(log), "--out", str(out), "--force"]).exit_code == 0
    junk = tmp_path / "junk.aris"
    junk.write_bytes(b"nope" * 10)
    bad = runner.invoke(cli, ["convert", str(junk), "--out", str(tmp_path / "b2")])
    assert bad.exit_code == 2 and "error: junk.aris" in bad.output and "Traceback" not in bad.output


def test_load_bundle_reads_a_native_bundle_without_touching_it(tmp_path: Path) -> None:
    from app.core.bundle import load_bundle

    root = _bundle(tmp_path / "user")
    pings = _glf(root / "sonar" / "log.glf", n=5)
    _video(root / "optical" / "cam.avi", n=8)
    (root / "optical" / "video.json").write_text(
        json.dumps({"start_time_s": 315_532_800 + T0_1980, "fps": 20})
    )
    before = sorted((str(p.relative_to(root)), p.stat().st_size) for p in root.rglob("*"))
    bundle = load_bundle(root)
    assert sorted((str(p.relative_to(root)), p.stat().st_size) for p in root.rglob("*")) == before
    assert len(bundle.sonar_frames) == 5 and len(bundle.optical_frames) == 8
    np.testing.assert_array_equal(bundle.read_sonar(bundle.sonar_frames[2]), pings[2].image)
    np.testing.assert_allclose(bundle.geometry().bearings_deg, pings[0].bearings_deg, atol=1e-8)
    assert bundle.sensor["sonar"]["model"] == "Gemini 720is" and bundle.sensor["optical"]["n_frames"] == 8
    # The sonar's 1980-epoch times (UTC here) line up with the video's UTC start.
    assert bundle.sonar_frames[0].timestamp_s == pytest.approx(bundle.optical_frames[0].timestamp_s)
    # The same bundle uploaded as a .zip expands inside the extraction folder.
    import shutil

    archive = Path(shutil.make_archive(str(tmp_path / "upload"), "zip", root))
    zipped = load_bundle(archive)
    assert len(zipped.sonar_frames) == 5 and len(zipped.optical_frames) == 8


def test_bag_with_one_camera_topic_fills_optical_too(tmp_path: Path) -> None:
    from app.core.formats.rosbag import PROJECTED_SONAR_IMAGE, sonar_typestore

    from .writers import camera_message, projected_sonar_message, write_bag

    root = _bundle(tmp_path / "b")
    store = sonar_typestore(True)
    bearings = sine_bearings_deg(16, 90.0)
    ranges = np.linspace(0.2, 5.0, 30)
    rng = np.random.default_rng(2)
    messages = []
    for i in range(3):
        t = 1.7e9 + i * 0.1
        sonar = rng.integers(0, 256, (30, 16), dtype=np.uint8)
        messages.append(
            (
                "/sonar",
                PROJECTED_SONAR_IMAGE,
                t,
                projected_sonar_message(store, sonar, bearings, ranges, t, ros1=True),
            )
        )
        messages.append(
            (
                "/cam",
                "sensor_msgs/msg/Image",
                t + 0.02,
                camera_message(store, np.full((48, 64, 3), 50 * i, np.uint8), t + 0.02, ros1=True),
            )
        )
    write_bag(root / "sonar" / "run.bag", messages, ros1=True)
    sensor = expand_native_sources(root)
    assert sensor["sonar"]["n_frames"] == 3 and sensor["optical"]["n_frames"] == 3
    optical = _csv(root / "optical" / "frames.csv")
    assert optical[2][1] == pytest.approx(1.7e9 + 0.22, abs=1e-6)
    assert cv2.imread(str(root / "optical" / optical[2][0])).shape == (48, 64, 3)
    runner = CliRunner()
    out = tmp_path / "cli"
    result = runner.invoke(
        cli,
        ["convert", str(root / "sonar" / "run.bag"), "--out", str(out), "--camera-topic", "/cam", "--json"],
    )
    assert result.exit_code == 0, result.output
    assert len(_csv(out / "optical" / "frames.csv")) == 3 and len(_csv(out / "sonar" / "frames.csv")) == 3


@pytest.mark.parametrize(("suffix", "fourcc"), [(".mp4", "mp4v"), (".avi", "MJPG")])
def test_video_containers_with_start_time_and_frame_rate(tmp_path: Path, suffix: str, fourcc: str) -> None:
    path = tmp_path / f"cam{suffix}"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 25.0, (64, 48))
    for i in range(10):
        writer.write(np.full((48, 64, 3), 20 * i, np.uint8))
    writer.release()
    frames = list(read_video(path, start_time_s=1000.0))
    assert [f.index for f in frames] == list(range(10))
    assert frames[-1].timestamp_s == pytest.approx(1000.0 + 9 / 25)
    assert abs(int(frames[5].image.mean()) - 100) <= 6
    assert list(read_video(path, start_time_s=0.0, fps=10.0))[3].timestamp_s == pytest.approx(0.3)
    cut = tmp_path / f"cut{suffix}"
    cut.write_bytes(path.read_bytes()[:200])
    with pytest.raises(InputError, match=f"cut{suffix}"):
        list(read_video(cut, start_time_s=0.0))
