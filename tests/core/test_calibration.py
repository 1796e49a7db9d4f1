"""Camera calibration from checkerboard views."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.core.calibration import board_points, calibrate, calibrate_folder, write_camera_json
from app.core.errors import InputError
from app.core.optics import CameraModel
from app.core.sim.calibration import board_json, render_board


def test_calibration_recovers_the_simulated_lens(sim_bundle: Path) -> None:
    truth = CameraModel.load(sim_bundle / "camera.json")
    board = json.loads((sim_bundle / "calibration" / "board.json").read_text())
    result = calibrate_folder(sim_bundle / "calibration", board)
    assert result.n_views >= 6
    assert result.rms_px < 0.5
    assert result.camera.width == truth.width and result.camera.height == truth.height
    assert result.camera.fx == pytest.approx(truth.fx, rel=0.03)
    assert result.camera.cx == pytest.approx(truth.cx, abs=0.03 * truth.width)
    assert result.camera.dist[0] == pytest.approx(truth.dist[0], abs=0.1)
    # The calibrated model maps the same pixels to nearly the same azimuths.
    pixels = np.array([[0.15 * truth.width, truth.height / 2], [0.85 * truth.width, truth.height / 2]])
    assert result.camera.azimuth_deg(pixels) == pytest.approx(truth.azimuth_deg(pixels), abs=2.0)


def test_board_points_follow_opencv_corner_order() -> None:
    points = board_points(3, 2, 0.5)
    assert points[:4, :2].tolist() == [[0.0, 0.0], [0.5, 0.0], [1.0, 0.0], [0.0, 0.5]]


def test_wrong_board_size_says_what_to_check() -> None:
    camera = CameraModel(320, 240, 180.0, 180.0, 160.0, 120.0, (-0.2, 0.05, 0.0, 0.0, 0.0))
    rng = np.random.default_rng(0)
    images = [(f"calibration/v{i}.png", render_board(camera, rng)) for i in range(3)]
    with pytest.raises(InputError, match="board.json"):
        calibrate(images, {"cols": 5, "rows": 4, "square_m": 0.03})
    assert board_json()["cols"] > 2


def test_mixed_image_sizes_are_refused() -> None:
    images = [("a.png", np.zeros((240, 320), np.uint8)), ("b.png", np.zeros((200, 320), np.uint8))]
    with pytest.raises(InputError, match="first calibration image"):
        calibrate(images, {"cols": 9, "rows": 6, "square_m": 0.03})


def test_camera_json_is_written_whole(tmp_path: Path) -> None:
    camera = CameraModel(320, 240, 180.0, 181.0, 160.0, 120.0, (-0.2, 0.05, 0.0, 0.0, 0.0))
    out = tmp_path / "camera.json"
    write_camera_json(camera, out)
    assert CameraModel.load(out) == camera
    assert [p.name for p in tmp_path.iterdir()] == ["camera.json"]
