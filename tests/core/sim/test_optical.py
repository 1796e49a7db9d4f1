"""The simulated camera: lens geometry that agrees with the sonar, and water that hides distant objects."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from app.core.sim.optical import render_optical
from app.core.sim.scene import snapshot_of
from app.core.sim.sensors import camera_model, sonar_geometry
from app.core.sim.sonar import render_sonar
from tests.core.sim.helpers import SMALL, flat_bed, pot_scene


def contrast(config, range_m: float, turbidity: float) -> float:
    """Mean colour difference between the pot and the same pixels without it."""
    snapshot, _, camera_pose = pot_scene(config, range_m, 0.0)
    camera = camera_model(config)
    image, views = render_optical(
        snapshot, camera_pose, camera, config, np.random.default_rng(0), flat_bed, turbidity=turbidity
    )
    empty, _ = render_optical(
        snapshot_of([]), camera_pose, camera, config, np.random.default_rng(0), flat_bed, turbidity=turbidity
    )
    x0, y0, x1, y1 = (int(v) for v in views[0].box)
    diff = np.abs(image[y0:y1, x0:x1].astype(float) - empty[y0:y1, x0:x1].astype(float))
    return float(diff.mean())


def test_turbidity_lowers_optical_contrast_with_distance() -> None:
    config = replace(SMALL, water_depth_m=30.0)
    clear_near, clear_far = contrast(config, 2.0, 0.15), contrast(config, 6.0, 0.15)
    turbid_near, turbid_far = contrast(config, 2.0, 1.6), contrast(config, 6.0, 1.6)
    assert clear_near > clear_far > 0
    assert turbid_near < clear_near and turbid_far < clear_far
    # In turbid water the pot all but vanishes a few metres out; in clear water it stays visible.
    assert turbid_far < 2.0 < clear_far


@pytest.mark.parametrize("bearing_deg", [-30.0, -8.0, 0.0, 12.0, 35.0])
def test_optical_box_azimuth_maps_onto_the_objects_sonar_columns(bearing_deg: float) -> None:
    config = replace(SMALL, water_depth_m=30.0)
    snapshot, sonar_pose, camera_pose = pot_scene(config, 3.0, bearing_deg)
    camera = camera_model(config)
    geometry = sonar_geometry(config)
    _, views = render_optical(snapshot, camera_pose, camera, config, np.random.default_rng(0), flat_bed)
    sonar = render_sonar(snapshot, sonar_pose, geometry, config, np.random.default_rng(0), flat_bed)
    # The geometric mapping of the engine: box edges -> rays -> azimuth -> sonar columns.
    az0, az1 = camera.box_azimuth_deg(views[0].box)
    col0, col1 = float(geometry.x_at_bearing(az0)), float(geometry.x_at_bearing(az1))
    x0, _, x1, _ = sonar.views[0].box
    overlap = min(col1, x1) - max(col0, x0)
    union = max(col1, x1) - min(col0, x0)
    # The sonar box also holds the beam's main-lobe spread of the echo (about a beam width).
    assert overlap / (col1 - col0) > 0.9 and overlap / union > 0.7
    # The lever arm only shifts the edges by the parallax of a 10 cm baseline at 3 m (< 2 deg); the
    # echo's main-lobe spread adds up to a beam width.
    assert abs(az0 - float(geometry.bearing_deg_at(x0))) < 2.0 + config.beamwidth_deg
    assert abs(az1 - float(geometry.bearing_deg_at(x1))) < 2.0 + config.beamwidth_deg


def test_lens_distortion_bends_the_frame_like_the_camera_model() -> None:
    config = SMALL
    camera = camera_model(config)
    # The raw frame spans the configured field of view through the distortion...
    left = camera.azimuth_deg(np.array([[0.0, camera.cy]]))[0]
    right = camera.azimuth_deg(np.array([[camera.width, camera.cy]]))[0]
    assert right - left == pytest.approx(config.optical_hfov_deg, abs=1.5)
    # ...and a pot straight ahead appears where the camera model projects it.
    snapshot, _, camera_pose = pot_scene(replace(config, water_depth_m=30.0), 3.0, 25.0)
    _, views = render_optical(snapshot, camera_pose, camera, config, np.random.default_rng(0), flat_bed)
    centre = camera.project(
        camera_pose.to_sensor(snapshot.objects[0].center[None])
        @ np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    )[0]
    x0, y0, x1, y1 = views[0].box
    assert x0 < centre[0] < x1 and y0 < centre[1] < y1
