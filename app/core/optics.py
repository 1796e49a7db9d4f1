"""Camera model (OpenCV pinhole + Brown-Conrady), undistortion and pixel -> azimuth.

Camera axes: x right, y down, z forward (OpenCV). The azimuth of a pixel is the angle of its
ray about the camera's vertical axis, ``atan(x_n)`` with ``x_n`` the undistorted normalised
x. Because camera and sonar are mounted facing the same way and tilted together, this is the
bearing the sonar measures for the same point (the sonar collapses elevation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from app.core.errors import InputError
from app.core.geometry import read_json

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)


@dataclass(frozen=True)
class CameraModel:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_coeffs(self) -> np.ndarray:
        return np.asarray(self.dist, dtype=np.float64)

    @property
    def hfov_deg(self) -> float:
        """Horizontal field of view of the undistorted pinhole."""
        return math.degrees(math.atan(self.cx / self.fx) + math.atan((self.width - self.cx) / self.fx))

    def to_json(self) -> dict[str, Any]:
        return {
            "width": self.width,
            "height": self.height,
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "dist": [float(d) for d in self.dist],
        }

    @classmethod
    def from_json(cls, data: Any, *, file: str = "camera.json") -> CameraModel:
        if not isinstance(data, dict):
            raise InputError("expected a JSON object", file=file)
        values: dict[str, float] = {}
        for name in ("width", "height", "fx", "fy", "cx", "cy"):
            value = data.get(name)
            if value is None:
                raise InputError(f"missing required field '{name}'", file=file, field=name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise InputError(f"'{name}' must be a finite number, got {value!r}", file=file, field=name)
            values[name] = float(value)
        for name in ("width", "height", "fx", "fy"):
            if values[name] <= 0:
                raise InputError(f"'{name}' must be positive, got {values[name]}", file=file, field=name)
        dist = data.get("dist", [0, 0, 0, 0, 0])
        if (
            not isinstance(dist, list)
            or not 4 <= len(dist) <= 5
            or not all(
                isinstance(d, int | float) and not isinstance(d, bool) and math.isfinite(d) for d in dist
            )
        ):
            raise InputError(
                "'dist' must be a list of 4 or 5 finite numbers [k1, k2, p1, p2, k3]", file=file, field="dist"
            )
        k1, k2, p1, p2, k3 = [float(d) for d in dist] + [0.0] * (5 - len(dist))
        return cls(
            int(values["width"]),
            int(values["height"]),
            values["fx"],
            values["fy"],
            values["cx"],
            values["cy"],
            (k1, k2, p1, p2, k3),
        )

    @classmethod
    def load(cls, path: str | Path) -> CameraModel:
        path = Path(path)
        return cls.from_json(read_json(path), file=path.name)

    def normalised(self, points_px: np.ndarray) -> np.ndarray:
        """Undistorted normalised image coordinates (x_n, y_n) of raw (distorted) pixels."""
        pts = np.asarray(points_px, dtype=np.float64).reshape(-1, 1, 2)
        if pts.size == 0:
            return np.zeros((0, 2))
        # OpenCV's default 5 fixed-point iterations leave pixels of error near the corners of a
        # strongly distorted wide-angle frame; iterate to convergence instead.
        return cv2.undistortPoints(pts, self.matrix, self.dist_coeffs, criteria=_UNDISTORT_CRITERIA).reshape(
            -1, 2
        )

    def undistort_points(self, points_px: np.ndarray) -> np.ndarray:
        """Raw pixels to pixels of the undistorted image (same camera matrix)."""
        normalised = self.normalised(points_px)
        return np.column_stack([normalised[:, 0] * self.fx + self.cx, normalised[:, 1] * self.fy + self.cy])

    def distort_points(self, points_undistorted_px: np.ndarray) -> np.ndarray:
        """Pixels of the undistorted image back to raw pixels."""
        pts = np.asarray(points_undistorted_px, dtype=np.float64).reshape(-1, 2)
        rays = np.column_stack(
            [(pts[:, 0] - self.cx) / self.fx, (pts[:, 1] - self.cy) / self.fy, np.ones(len(pts))]
        )
        projected, _ = cv2.projectPoints(
            rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.matrix, self.dist_coeffs
        )
        return projected.reshape(-1, 2)

    def project(self, points_cam_m: np.ndarray) -> np.ndarray:
        """Project 3D points in camera coordinates (z forward) to raw pixels."""
        pts = np.asarray(points_cam_m, dtype=np.float64).reshape(-1, 1, 3)
        projected, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), self.matrix, self.dist_coeffs)
        return projected.reshape(-1, 2)

    def azimuth_deg(self, points_px: np.ndarray) -> np.ndarray:
        """Azimuth (degrees, positive to the right) of the rays through raw pixels."""
        return np.degrees(np.arctan(self.normalised(points_px)[:, 0]))

    def box_azimuth_deg(
        self, box: tuple[float, float, float, float], samples: int = 9
    ) -> tuple[float, float]:
        """Azimuth extent of a raw-image box; its vertical edges bend under distortion, so sample them."""
        x0, y0, x1, y1 = box
        ys = np.linspace(y0, y1, samples)
        left = self.azimuth_deg(np.column_stack([np.full(samples, x0), ys]))
        right = self.azimuth_deg(np.column_stack([np.full(samples, x1), ys]))
        return float(left.min()), float(right.max())

    def undistort_box(
        self, box: tuple[float, float, float, float], samples: int = 9
    ) -> tuple[float, float, float, float]:
        """Axis-aligned box in the undistorted image enclosing a raw-image box."""
        x0, y0, x1, y1 = box
        t = np.linspace(0.0, 1.0, samples)
        xs = np.concatenate(
            [x0 + (x1 - x0) * t, np.full(samples, x1), x0 + (x1 - x0) * t, np.full(samples, x0)]
        )
        ys = np.concatenate(
            [np.full(samples, y0), y0 + (y1 - y0) * t, np.full(samples, y1), y0 + (y1 - y0) * t]
        )
        pts = self.undistort_points(np.column_stack([xs, ys]))
        return float(pts[:, 0].min()), float(pts[:, 1].min()), float(pts[:, 0].max()), float(pts[:, 1].max())

    def undistort_maps(self) -> tuple[np.ndarray, np.ndarray]:
        return _undistort_maps(self)

    def undistort_image(self, image: np.ndarray) -> np.ndarray:
        """Undistorted frame with the same camera matrix (so box coordinates stay comparable)."""
        map_x, map_y = _undistort_maps(self)
        return cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


_MAP_CACHE: dict[CameraModel, tuple[np.ndarray, np.ndarray]] = {}


def _undistort_maps(camera: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    maps = _MAP_CACHE.get(camera)
    if maps is None:
        maps = cv2.initUndistortRectifyMap(
            camera.matrix,
            camera.dist_coeffs,
            None,
            camera.matrix,
            (camera.width, camera.height),
            cv2.CV_32FC1,
        )
        if len(_MAP_CACHE) > 8:
            _MAP_CACHE.clear()
        _MAP_CACHE[camera] = maps
    return maps
