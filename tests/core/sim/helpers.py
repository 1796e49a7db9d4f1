"""Small scenes with one object at a known place, seen by the simulated sensors."""

from __future__ import annotations

import math

import numpy as np

from app.core.sim.config import SimConfig
from app.core.sim.scene import Snapshot, pot, snapshot_of
from app.core.sim.sensors import SensorPose, camera_pose, sonar_pose
from app.core.sim.trajectory import Pose, body_rotation

SMALL = SimConfig(n_beams=256, n_ranges=600, optical_width=320, optical_height=240, range_max_m=10.0)


def flat_bed(x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
    """A uniform seabed: no texture, so only the physics varies."""
    return np.ones_like(np.asarray(x_m, dtype=np.float32))


def auv_pose(depth_m: float = 0.5) -> Pose:
    """The AUV at the origin heading north."""
    return Pose(np.array([0.0, 0.0, -depth_m]), body_rotation(0.0, 0.0, 0.0), 0.0)


def point_in_sonar(
    config: SimConfig, range_m: float, bearing_deg: float, elevation_deg: float = 0.0, depth_m: float = 0.5
) -> np.ndarray:
    """World position of a point at a given range, bearing and elevation from the sonar."""
    sensor = sonar_pose(config, auv_pose(depth_m))
    b, e = math.radians(bearing_deg), math.radians(elevation_deg)
    local = range_m * np.array([math.cos(e) * math.sin(b), math.cos(e) * math.cos(b), math.sin(e)])
    return sensor.origin + sensor.rotation @ local


def pot_scene(
    config: SimConfig, range_m: float, bearing_deg: float, elevation_deg: float = 0.0, depth_m: float = 0.5
) -> tuple[Snapshot, SensorPose, SensorPose]:
    """A pot whose centre lies at (range, bearing, elevation) from the sonar; both sensor poses."""
    center = point_in_sonar(config, range_m, bearing_deg, elevation_deg, depth_m)
    snapshot = snapshot_of([pot(1, center)])
    pose = auv_pose(depth_m)
    return snapshot, sonar_pose(config, pose), camera_pose(config, pose)
