"""Checkerboard views rendered through the simulated lens, for camera calibration."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from app.core.optics import CameraModel
from app.core.sim.sensors import distort_normalised, undistort_normalised
from app.core.sim.trajectory import rot_x, rot_y, rot_z

BOARD_COLS = 9
BOARD_ROWS = 6
SQUARE_M = 0.03


def board_json() -> dict[str, float]:
    return {"cols": BOARD_COLS, "rows": BOARD_ROWS, "square_m": SQUARE_M}


def _board_pose(camera: CameraModel, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A board pose (origin, rotation in OpenCV camera axes) whose whole board and margin are in view."""
    squares_u, squares_v = BOARD_COLS + 1, BOARD_ROWS + 1
    size_u, size_v = squares_u * SQUARE_M, squares_v * SQUARE_M
    # Distance at which the board spans about 55 % of the frame width (squares of 15+ px at 320 wide).
    base_z = size_u / (0.55 * camera.width / camera.fx)
    for _ in range(400):
        rotation = (
            rot_z(rng.uniform(-0.3, 0.3)) @ rot_x(rng.uniform(-0.45, 0.45)) @ rot_y(rng.uniform(-0.45, 0.45))
        )
        z = base_z * rng.uniform(0.85, 1.2)
        half_w = math.tan(math.atan(camera.cx / camera.fx) * 0.8) * z
        half_h = math.tan(math.atan(camera.cy / camera.fy) * 0.8) * z
        centre = np.array([rng.uniform(-half_w, half_w), rng.uniform(-half_h, half_h), z])
        origin = centre - rotation @ np.array([size_u / 2, size_v / 2, 0.0])
        corners = (
            np.array(
                [
                    [-1, -1, 0],
                    [squares_u + 1, -1, 0],
                    [-1, squares_v + 1, 0],
                    [squares_u + 1, squares_v + 1, 0],
                ],
                dtype=np.float64,
            )
            * SQUARE_M
        )
        points = origin + corners @ rotation.T
        if np.any(points[:, 2] < 0.05):
            continue
        px = distort_normalised(camera, points[:, :2] / points[:, 2:3])
        if (
            px[:, 0].min() > 4
            and px[:, 0].max() < camera.width - 5
            and px[:, 1].min() > 4
            and px[:, 1].max() < camera.height - 5
        ):
            return origin, rotation
    raise RuntimeError("could not place a calibration board in view")


@lru_cache(maxsize=2)
def _subpixel_rays(camera: CameraModel, s: int) -> tuple[np.ndarray, np.ndarray]:
    """Undistorted rays (OpenCV axes, z = 1) through s x s sub-pixels of every raw pixel."""
    offsets = (np.arange(s) + 0.5) / s - 0.5
    v, u = np.mgrid[0 : camera.height * s, 0 : camera.width * s].astype(np.float64)
    u = u // s + offsets[(u % s).astype(int)]
    v = v // s + offsets[(v % s).astype(int)]
    xy = undistort_normalised(camera, np.stack([u, v], axis=-1))
    return np.concatenate([xy, np.ones(xy.shape[:2] + (1,))], axis=-1), u


def render_board(camera: CameraModel, rng: np.random.Generator, supersample: int = 3) -> np.ndarray:
    """One greyscale view of the board through the lens (antialiased by supersampling)."""
    origin, rotation = _board_pose(camera, rng)
    s = supersample
    rays, u = _subpixel_rays(camera, s)
    normal = rotation[:, 2]
    t = (origin @ normal) / (rays @ normal)
    local = (rays * t[..., None] - origin) @ rotation
    cu = np.floor(local[..., 0] / SQUARE_M)
    cv = np.floor(local[..., 1] / SQUARE_M)
    on_board = (cu >= 0) & (cu < BOARD_COLS + 1) & (cv >= 0) & (cv < BOARD_ROWS + 1)
    in_margin = (cu >= -1) & (cu < BOARD_COLS + 2) & (cv >= -1) & (cv < BOARD_ROWS + 2)
    value = np.full(t.shape, 0.25)
    value[in_margin] = 0.9
    value[on_board & ((cu + cv) % 2 == 0)] = 0.08
    # Uneven light across the board and a darker periphery.
    value *= 0.8 + 0.2 * np.cos(u / camera.width * 2.0 + rng.uniform(0, 6.28))
    value = value.reshape(camera.height, s, camera.width, s).mean(axis=(1, 3))
    value += rng.normal(0, 0.01, value.shape)
    return (np.clip(value, 0, 1) * 255 + 0.5).astype(np.uint8)
