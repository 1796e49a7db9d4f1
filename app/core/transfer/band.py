"""Optical box -> sonar column band (paper III.C, first step), and what the camera shows."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.core.boxes import Box
from app.core.geometry import SonarGeometry
from app.core.optics import CameraModel
from app.core.params import TransferParams


@dataclass
class Request:
    """One band to search: the optical box's class, column edges (unclipped), expected range."""

    label: str
    band: tuple[float, float]
    expected_range_m: float | None
    score: float | None
    shared: bool = False  # another optical box's band overlaps this one


def bands_overlap(a: Request, b: Request) -> bool:
    return a.band[0] < b.band[1] and b.band[0] < a.band[1]


def optical_band(
    box: Box, camera: CameraModel, geometry: SonarGeometry, params: TransferParams
) -> tuple[float, float]:
    """Sonar column edges [c0, c1) covered by an optical box (raw distorted pixels)."""
    if params.mapping == "linear":
        # Paper: normalised x of the undistorted box times the sonar image width.
        ux0, _, ux1, _ = camera.undistort_box(box.xyxy)
        ux0, ux1 = min(max(ux0, 0.0), camera.width), min(max(ux1, 0.0), camera.width)
        return ux0 / camera.width * geometry.n_beams, ux1 / camera.width * geometry.n_beams
    az0, az1 = camera.box_azimuth_deg(box.xyxy)
    return bearing_band(az0, az1, geometry)


def bearing_band(az0_deg: float, az1_deg: float, geometry: SonarGeometry) -> tuple[float, float]:
    """Column edges of a camera-azimuth interval; yaw_offset_deg = sonar boresight - camera boresight."""
    lo, hi = sorted((az0_deg, az1_deg))
    c0 = float(geometry.x_at_bearing(lo - geometry.yaw_offset_deg))
    c1 = float(geometry.x_at_bearing(hi - geometry.yaw_offset_deg))
    return c0, c1


def in_camera_view(
    references: list[Box],
    optical_truth: list[Box],
    camera: CameraModel,
    geometry: SonarGeometry,
    *,
    tolerance_deg: float = 1.0,
) -> list[bool]:
    """Per sonar reference box: does the paired optical frame show an object of its class over its columns?

    A sonar labeller "looking at the corresponding optical images" (paper II.C) can only label what
    the camera shows; objects outside the camera's view or past its visibility are counted apart.
    ``tolerance_deg`` allows for the lever-arm parallax and the time gap between the two frames.
    """
    bands: dict[str, list[tuple[float, float]]] = {}
    for box in optical_truth:
        az0, az1 = camera.box_azimuth_deg(box.xyxy)
        bands.setdefault(box.label, []).append(
            bearing_band(az0 - tolerance_deg, az1 + tolerance_deg, geometry)
        )
    return [any(c0 < ref.x1 and ref.x0 < c1 for c0, c1 in bands.get(ref.label, [])) for ref in references]


def expected_range_m(box: Box, camera: CameraModel, class_sizes_m: dict[str, float]) -> float | None:
    """Range at which an object of the class's size subtends the optical box (None if size unknown)."""
    size = class_sizes_m.get(box.label)
    if size is None:
        return None
    x0, y0, x1, y1 = box.xyxy
    corners = camera.normalised(
        np.array(
            [
                [x0, y0],
                [x1, y0],
                [x0, y1],
                [x1, y1],
                [(x0 + x1) / 2, y0],
                [(x0 + x1) / 2, y1],
                [x0, (y0 + y1) / 2],
                [x1, (y0 + y1) / 2],
            ]
        )
    )
    az = np.arctan(corners[:, 0])
    el = np.arctan(corners[:, 1])
    extent_rad = max(float(az.max() - az.min()), float(el.max() - el.min()))
    if extent_rad <= 1e-6:
        return None
    return size / (2.0 * math.tan(extent_rad / 2.0))
