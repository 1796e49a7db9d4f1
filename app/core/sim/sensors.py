"""Sensor models and mounting: the camera's lens and rays, the sonar's grid, both poses on the AUV."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from app.core.geometry import SonarGeometry, SonarSpec, bearing_table_deg
from app.core.optics import CameraModel
from app.core.sim.config import SimConfig
from app.core.sim.trajectory import Pose, rot_x, rot_z

# Sensor frame axes: x right, y boresight, z up. OpenCV camera axes are x right, y down, z forward.
SENSOR_TO_OPENCV = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


@dataclass(frozen=True)
class SensorPose:
    """Origin and world-from-sensor rotation (sensor axes x right, y boresight, z up)."""

    origin: np.ndarray
    rotation: np.ndarray

    def to_sensor(self, points_world: np.ndarray) -> np.ndarray:
        return (np.asarray(points_world) - self.origin) @ self.rotation


def camera_model(config: SimConfig) -> CameraModel:
    """The simulated lens: the raw frame spans ``optical_hfov_deg`` through the Brown-Conrady distortion."""
    width, height = config.optical_width, config.optical_height
    x_n = math.tan(math.radians(config.optical_hfov_deg / 2))
    r2 = x_n * x_n
    x_d = x_n * (1 + config.k1 * r2 + config.k2 * r2 * r2)
    fx = (width / 2) / x_d
    # A principal point slightly off centre, as real calibrations find.
    return CameraModel(
        width,
        height,
        round(fx, 4),
        round(fx, 4),
        round(width * 0.505, 4),
        round(height * 0.494, 4),
        (config.k1, config.k2, 0.0, 0.0, 0.0),
    )


def calibrated_camera(camera: CameraModel, scale: float, rng: np.random.Generator) -> CameraModel:
    """What a calibration in the field gives for the true lens ``camera``: each parameter off by a
    typical error (``scale`` = 1): fx 1 % (fy follows it within 0.2 %), the principal point 3 px at
    640 px wide, k1 0.01, k2 0.005, tangential terms 5e-4 and k3 0.002."""
    fx = camera.fx * (1 + 0.01 * scale * rng.standard_normal())
    fy = fx * camera.fy / camera.fx * (1 + 0.002 * scale * rng.standard_normal())
    px = 3.0 * camera.width / 640
    cx = camera.cx + px * scale * rng.standard_normal()
    cy = camera.cy + px * scale * rng.standard_normal()
    k1, k2, p1, p2, k3 = (tuple(camera.dist) + (0.0,) * 5)[:5]
    errors = scale * rng.standard_normal(5) * np.array([0.01, 0.005, 5e-4, 5e-4, 0.002])
    d = [round(float(v), 6) for v in (k1, k2, p1, p2, k3) + errors]
    return CameraModel(
        camera.width,
        camera.height,
        round(fx, 4),
        round(fy, 4),
        round(cx, 4),
        round(cy, 4),
        (d[0], d[1], d[2], d[3], d[4]),
    )


def sonar_spec(config: SimConfig) -> SonarSpec:
    bearings = bearing_table_deg(config.sonar_fov_deg, config.n_beams, config.spacing)
    return SonarSpec(
        0.0, config.range_max_m, tuple(float(b) for b in bearings), config.yaw_offset_deg, config.n_ranges
    )


def sonar_geometry(config: SimConfig) -> SonarGeometry:
    return sonar_spec(config).geometry()


def sonar_pose(config: SimConfig, pose: Pose) -> SensorPose:
    rotation = (
        pose.rotation @ rot_x(-math.radians(config.tilt_deg)) @ rot_z(-math.radians(config.yaw_offset_deg))
    )
    return SensorPose(pose.position.copy(), rotation)


def camera_pose(config: SimConfig, pose: Pose) -> SensorPose:
    """The camera sits at the lever arm (body right, forward, up) from the sonar."""
    rotation = pose.rotation @ rot_x(-math.radians(config.tilt_deg))
    return SensorPose(
        pose.position + pose.rotation @ np.asarray(config.lever_arm_m, dtype=np.float64), rotation
    )


def undistort_normalised(camera: CameraModel, points_px: np.ndarray) -> np.ndarray:
    """Exact inverse of the radial distortion by Newton iterations (normalised undistorted x, y)."""
    k1, k2 = camera.dist[0], camera.dist[1]
    xd = (points_px[..., 0] - camera.cx) / camera.fx
    yd = (points_px[..., 1] - camera.cy) / camera.fy
    rd = np.hypot(xd, yd)
    ru = rd.copy()
    for _ in range(12):
        f = ru * (1 + k1 * ru**2 + k2 * ru**4) - rd
        df = 1 + 3 * k1 * ru**2 + 5 * k2 * ru**4
        ru = ru - f / np.maximum(df, 1e-6)
    scale = np.where(rd > 1e-12, ru / np.maximum(rd, 1e-12), 1.0)
    return np.stack([xd * scale, yd * scale], axis=-1)


def distort_normalised(camera: CameraModel, xy_n: np.ndarray) -> np.ndarray:
    """Raw pixel coordinates of normalised undistorted points."""
    k1, k2 = camera.dist[0], camera.dist[1]
    r2 = xy_n[..., 0] ** 2 + xy_n[..., 1] ** 2
    factor = 1 + k1 * r2 + k2 * r2 * r2
    return np.stack(
        [xy_n[..., 0] * factor * camera.fx + camera.cx, xy_n[..., 1] * factor * camera.fy + camera.cy],
        axis=-1,
    )


@lru_cache(maxsize=4)
def camera_rays(camera: CameraModel) -> np.ndarray:
    """Unit ray per raw pixel centre, in sensor axes (x right, y boresight, z up), shape (H, W, 3)."""
    v, u = np.mgrid[0 : camera.height, 0 : camera.width].astype(np.float64)
    xy = undistort_normalised(camera, np.stack([u, v], axis=-1))
    rays = np.stack([xy[..., 0], np.ones_like(u), -xy[..., 1]], axis=-1)
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    rays = rays.astype(np.float32)
    rays.setflags(write=False)
    return rays


def project_to_camera(camera: CameraModel, points_sensor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Raw pixel coordinates (OpenCV convention) of sensor-frame points and their depth along boresight."""
    depth = points_sensor[..., 1]
    safe = np.where(depth > 1e-6, depth, 1e-6)
    xy_n = np.stack([points_sensor[..., 0] / safe, -points_sensor[..., 2] / safe], axis=-1)
    return distort_normalised(camera, xy_n), depth
