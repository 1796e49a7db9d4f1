"""Whole simulated bundles: layout, labels, timing, calibration, determinism, bad input."""

from __future__ import annotations

import csv
import hashlib
import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from app.cli import cli
from app.core.boxes import iou, read_yolo
from app.core.errors import InputError
from app.core.geometry import SonarSpec
from app.core.optics import CameraModel
from app.core.sim import SimConfig, simulate_survey

TINY = SimConfig(
    pairs=6, seed=3, n_beams=64, n_ranges=200, optical_width=160, optical_height=120, calibration_images=2
)


def frames(bundle: Path, sensor: str) -> list[tuple[str, float]]:
    with open(bundle / sensor / "frames.csv") as handle:
        return [(row["file"], float(row["timestamp"])) for row in csv.DictReader(handle)]


def digest(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def test_bundle_has_the_documented_layout(sim_bundle: Path) -> None:
    survey = json.loads((sim_bundle / "survey.json").read_text())
    assert survey["classes"] == ["person", "pot", "pan"]
    camera = CameraModel.load(sim_bundle / "camera.json")
    spec = SonarSpec.load(sim_bundle / "sonar.json")
    assert np.all(np.diff(spec.bearings_deg) > 0) and spec.bearings_deg[0] < 0 < spec.bearings_deg[-1]
    assert spec.range_min_m == 0.0 and spec.range_max_m == 20.0
    sonar, optical = frames(sim_bundle, "sonar"), frames(sim_bundle, "optical")
    assert len(sonar) == 24 and len(optical) > 2 * len(sonar)
    for name, _ in sonar[:3]:
        image = cv2.imread(str(sim_bundle / "sonar" / name), cv2.IMREAD_UNCHANGED)
        assert image.dtype == np.uint8 and image.shape == (400, 128)
        stem = Path(name).stem
        read_yolo(sim_bundle / "truth" / "sonar" / f"{stem}.txt", 128, 400, survey["classes"])
    for name, _ in optical[:3]:
        image = cv2.imread(str(sim_bundle / "optical" / name), cv2.IMREAD_COLOR)
        assert image.shape == (camera.height, camera.width, 3)
        read_yolo(
            sim_bundle / "labels" / "optical" / f"{Path(name).stem}.txt",
            camera.width,
            camera.height,
            survey["classes"],
        )
    board = json.loads((sim_bundle / "calibration" / "board.json").read_text())
    assert set(board) == {"cols", "rows", "square_m"}
    with open(sim_bundle / "truth" / "objects.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert {r["class"] for r in rows} == {"person", "pot", "pan"}
    assert {r["sensor"] for r in rows} == {"sonar", "optical"}


def test_survey_json_gives_the_size_of_every_class_as_the_scene_builds_it(sim_bundle: Path) -> None:
    from app.core.bundle import load_bundle
    from app.core.sim.scene import Scene

    sizes = json.loads((sim_bundle / "survey.json").read_text())["class_sizes_m"]
    assert load_bundle(sim_bundle, check_images=False).class_sizes_m == sizes
    assert set(sizes) == {"person", "pot", "pan"}
    config = SimConfig(pairs=20, seed=2)
    scene = Scene(config, 30.0, np.random.default_rng([2, 1]))
    for obj in scene.at(4.0).objects:
        # The longest side of the object's box in the frame of its largest part.
        frame = max(obj.parts, key=lambda p: float(np.prod(p.size))).rotation
        local = np.concatenate([p.corners() for p in obj.parts]) @ frame
        if obj.label == "pot":  # corners() bounds a cylinder by its box: the pot's side is 0.4 m
            local = obj.parts[0].corners() @ frame
        assert float(np.ptp(local, axis=0).max()) == pytest.approx(sizes[obj.label], rel=0.12), obj.label


def test_camera_json_is_a_realistic_calibration_of_the_true_lens(sim_bundle: Path, tmp_path: Path) -> None:
    written = CameraModel.load(sim_bundle / "camera.json")
    true = CameraModel.load(sim_bundle / "truth" / "camera.json")
    assert written != true
    assert written.fx == pytest.approx(true.fx, rel=0.04) and written.fx != pytest.approx(true.fx, rel=1e-4)
    assert abs(written.cx - true.cx) < 6 and abs(written.cy - true.cy) < 6
    assert abs(written.dist[0] - true.dist[0]) < 0.05
    exact = simulate_survey(tmp_path / "exact", replace(TINY, calibration_error=0.0, workers=1))
    assert CameraModel.load(exact / "camera.json") == CameraModel.load(exact / "truth" / "camera.json")


def test_objects_appear_in_sonar_truth_over_the_survey(sim_bundle: Path) -> None:
    labels = [
        line.split()[0]
        for p in (sim_bundle / "truth" / "sonar").glob("*.txt")
        for line in p.read_text().splitlines()
    ]
    assert len(labels) >= 6


def test_manual_labels_are_jittered_truth(sim_bundle: Path) -> None:
    classes = ["person", "pot", "pan"]
    manual_files = sorted((sim_bundle / "labels" / "sonar").glob("*.txt"))
    assert manual_files
    compared = 0
    for path in manual_files:
        truth = read_yolo(sim_bundle / "truth" / "sonar" / path.name, 128, 400, classes)
        for box in read_yolo(path, 128, 400, classes):
            best = max((iou(box.xyxy, t.xyxy) for t in truth if t.label == box.label), default=0.0)
            assert best > 0.3
            compared += 1
    assert compared > 0


def test_pairing_gaps_follow_the_frame_rate_jitter(sim_bundle_full: Path) -> None:
    sonar = np.array([t for _, t in frames(sim_bundle_full, "sonar")])
    optical = np.array([t for _, t in frames(sim_bundle_full, "optical")])
    intervals = np.diff(sonar)
    assert np.all(intervals >= 1 / 11.0 - 1e-6) and np.all(intervals <= 1 / 7.5 + 1e-6)
    assert intervals.std() > 0.003  # the ping rate really varies
    assert np.diff(optical).mean() == pytest.approx(0.05, abs=0.002)
    nearest = np.abs(optical[None, :] - sonar[:, None]).min(axis=1)
    # Optical frames every 50 ms: the nearest is at most ~25 ms away, on average about half that.
    assert nearest.max() < 0.028 and 0.004 < nearest.mean() < 0.02


def test_full_size_frames_look_like_gemini_data(sim_bundle_full: Path) -> None:
    spec = SonarSpec.load(sim_bundle_full / "sonar.json")
    assert spec.n_beams == 512
    bright = []
    for name, _ in frames(sim_bundle_full, "sonar"):
        image = cv2.imread(str(sim_bundle_full / "sonar" / name), cv2.IMREAD_UNCHANGED)
        assert image.shape == (1500, 512)
        # Sparse bright returns on a grey speckle background: the display's gamma and gain lift
        # the background to about a quarter of full scale, as on a real FLS display.
        assert 40 < np.median(image) < 110 and np.percentile(image, 99) < 170
        for box in read_yolo(
            sim_bundle_full / "truth" / "sonar" / f"{Path(name).stem}.txt",
            512,
            1500,
            ["person", "pot", "pan"],
        ):
            patch = image[int(box.y0) : int(box.y1), int(box.x0) : int(box.x1)]
            # A box reaches out to where its echo fades into the background: judge it by its
            # brightest cells.
            bright.append(np.percentile(patch, 99) > 1.6 * np.median(image))
    assert bright and np.mean(bright) > 0.8


def test_calibration_views_recover_the_camera(sim_bundle: Path) -> None:
    camera = CameraModel.load(sim_bundle / "camera.json")
    board = json.loads((sim_bundle / "calibration" / "board.json").read_text())
    pattern = (board["cols"], board["rows"])
    grid = np.zeros((pattern[0] * pattern[1], 3), np.float32)
    grid[:, :2] = np.mgrid[0 : pattern[0], 0 : pattern[1]].T.reshape(-1, 2) * board["square_m"]
    object_points, image_points = [], []
    for path in sorted((sim_bundle / "calibration").glob("*.png")):
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        found, corners = cv2.findChessboardCorners(image, pattern)
        if found:
            corners = cv2.cornerSubPix(
                image,
                corners,
                (5, 5),
                (-1, -1),
                (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3),
            )
            object_points.append(grid)
            image_points.append(corners)
    assert len(object_points) >= 6
    rms, matrix, dist, _, _ = cv2.calibrateCamera(
        object_points, image_points, (camera.width, camera.height), None, None
    )
    assert rms < 0.5
    # The boards are seen through the true lens (truth/camera.json); camera.json is one calibration of it.
    true = CameraModel.load(sim_bundle / "truth" / "camera.json")
    assert matrix[0, 0] == pytest.approx(true.fx, rel=0.03)
    assert dist[0, 0] < 0 and dist[0, 0] == pytest.approx(true.dist[0], abs=0.1)


def test_same_seed_gives_identical_bytes_whatever_the_process_count(tmp_path: Path) -> None:
    one = simulate_survey(tmp_path / "one", replace(TINY, workers=1))
    two = simulate_survey(tmp_path / "two", replace(TINY, workers=2))
    other = simulate_survey(tmp_path / "other", replace(TINY, seed=4, workers=1))
    assert digest(one) == digest(two)
    assert digest(one) != digest(other)


def test_refuses_to_overwrite_and_leaves_nothing_half_written(tmp_path: Path) -> None:
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "keep.txt").write_text("mine")
    with pytest.raises(InputError, match="not an empty folder"):
        simulate_survey(taken, TINY)
    assert [p.name for p in taken.iterdir()] == ["keep.txt"]

    def interrupt(done: int, total: int) -> None:
        if done > 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        simulate_survey(tmp_path / "partial", replace(TINY, workers=1), progress=interrupt)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken"]


def test_cli_writes_a_bundle_and_explains_bad_options(tmp_path: Path) -> None:
    runner = CliRunner()
    result = runner.invoke(
        cli,
        [
            "simulate",
            str(tmp_path / "b"),
            "--pairs",
            "3",
            "--n-beams",
            "64",
            "--n-ranges",
            "200",
            "--optical-width",
            "160",
            "--optical-height",
            "120",
            "--calibration-images",
            "0",
            "--scenario",
            "low-snr",
            "--workers",
            "1",
        ],
    )
    assert result.exit_code == 0, result.output
    assert json.loads((tmp_path / "b" / "survey.json").read_text())["simulator"]["snr_db"] == 14.0
    # Another sonar: 256 beams over 120 deg out to 15 m, its own blanking.
    other = runner.invoke(
        cli,
        [
            "simulate",
            str(tmp_path / "other"),
            "--pairs",
            "2",
            "--beams",
            "256",
            "--fov-deg",
            "120",
            "--range-max-m",
            "15",
            "--ranges",
            "300",
            "--blanking-m",
            "0.8",
            "--optical-width",
            "160",
            "--optical-height",
            "120",
            "--calibration-images",
            "0",
            "--workers",
            "1",
        ],
    )
    assert other.exit_code == 0, other.output
    spec = SonarSpec.load(tmp_path / "other" / "sonar.json")
    assert spec.n_beams == 256 and spec.range_max_m == 15.0
    assert spec.bearings_deg[0] == pytest.approx(-60.0) and spec.bearings_deg[-1] == pytest.approx(60.0)
    assert json.loads((tmp_path / "other" / "survey.json").read_text())["simulator"]["blanking_m"] == 0.8
    help_text = runner.invoke(cli, ["simulate", "--help"], env={"COLUMNS": "200"}).output
    for option in (
        "--beams",
        "--fov-deg",
        "--range-max-m",
        "--blanking-m",
        "--speckle-looks",
        "--snr-db",
        "--beam-ripple-db",
        "--calibration-error",
        "--volume-db",
        "--range-average-m",
        "--display-gamma",
        "--display-top-db",
    ):
        assert option in help_text
    gamma = runner.invoke(cli, ["simulate", str(tmp_path / "e"), "--display-gamma", "0", "--volume-db", "5"])
    assert gamma.exit_code == 2 and "Traceback" not in gamma.output
    assert "display-gamma" in gamma.output and "volume-db" in gamma.output
    assert not (tmp_path / "e").exists()
    bad = runner.invoke(cli, ["simulate", str(tmp_path / "c"), "--pairs", "0", "--turbidity", "-1"])
    assert bad.exit_code == 2
    assert "pairs" in bad.output and "turbidity" in bad.output and "Traceback" not in bad.output
    unknown = runner.invoke(cli, ["simulate", str(tmp_path / "d"), "--scenario", "foggy"])
    assert unknown.exit_code == 2 and "same-bearing" in unknown.output
    assert not (tmp_path / "c").exists() and not (tmp_path / "d").exists()
