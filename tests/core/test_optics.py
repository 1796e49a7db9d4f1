"""Camera model: undistortion and pixel azimuths."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.core.errors import InputError
from app.core.optics import CameraModel

CAMERA = CameraModel(640, 480, 293.0, 293.0, 320.0, 240.0, (-0.3, 0.08, 0.0, 0.0, 0.0))


def test_distort_and_undistort_round_trip() -> None:
    pts = np.array([[320.0, 240.0], [100.0, 240.0], [600.0, 50.0], [20.0, 460.0]])
    undistorted = CAMERA.undistort_points(pts)
    assert np.allclose(CAMERA.distort_points(undistorted), pts, atol=0.05)


def test_azimuth_of_a_projected_point_is_its_true_direction() -> None:
    for azimuth_deg in (-40.0, -10.0, 0.0, 25.0):
        a = math.radians(azimuth_deg)
        pixel = CAMERA.project(np.array([[3 * math.sin(a), 0.4, 3 * math.cos(a)]]))
        assert CAMERA.azimuth_deg(pixel)[0] == pytest.approx(azimuth_deg, abs=0.05)


def test_barrel_distortion_bends_box_edges_so_the_box_azimuth_samples_them() -> None:
    left, right = CAMERA.box_azimuth_deg((20.0, 20.0, 620.0, 460.0))
    assert left < -40 and right > 40
    ux0, _, ux1, _ = CAMERA.undistort_box((20.0, 20.0, 620.0, 460.0))
    assert ux0 < 20 and ux1 > 620  # undistortion stretches the edges outwards


def test_camera_json_errors_name_the_field() -> None:
    with pytest.raises(InputError) as info:
        CameraModel.from_json({"width": 640, "height": 480, "fx": -1, "fy": 1, "cx": 1, "cy": 1})
    assert info.value.problems[0].field == "fx"
    with pytest.raises(InputError, match="dist"):
        CameraModel.from_json({"width": 640, "height": 480, "fx": 1, "fy": 1, "cx": 1, "cy": 1, "dist": [1]})
