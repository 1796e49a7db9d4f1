"""Side-by-side pictures of a simulated pair (optical, polar sonar, fan sonar) with truth boxes drawn."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np

from app.core.boxes import read_yolo
from app.core.errors import InputError
from app.core.geometry import SonarGeometry, SonarSpec, polar_box_to_fan, polar_to_fan
from app.core.optics import CameraModel

COLOURS = {"person": (80, 220, 80), "pot": (60, 160, 255), "pan": (255, 120, 200)}


def nearest_optical(bundle: Path, sonar_file: str) -> str:
    """The optical frame with the timestamp nearest to a sonar frame's."""
    with open(bundle / "sonar" / "frames.csv") as handle:
        sonar = {row["file"]: float(row["timestamp"]) for row in csv.DictReader(handle)}
    with open(bundle / "optical" / "frames.csv") as handle:
        optical = [(row["file"], float(row["timestamp"])) for row in csv.DictReader(handle)]
    stamp = sonar[sonar_file]
    return min(optical, key=lambda item: abs(item[1] - stamp))[0]


def pair_preview(
    bundle: Path,
    sonar_file: str,
    *,
    height_px: int = 360,
    labels: str = "truth",
    max_range_m: float | None = None,
    gain: float = 1.0,
) -> np.ndarray:
    """One BGR picture: optical frame with its boxes, polar sonar and fan sonar with the truth boxes.

    ``max_range_m`` crops the sonar to the near ranges and ``gain`` brightens it, for display only.
    """
    classes = json.loads((bundle / "survey.json").read_text())["classes"]
    spec = SonarSpec.load(bundle / "sonar.json")
    camera = CameraModel.load(bundle / "camera.json")
    optical_file = nearest_optical(bundle, sonar_file)
    optical = cv2.imread(str(bundle / "optical" / optical_file), cv2.IMREAD_COLOR)
    polar = cv2.imread(str(bundle / "sonar" / sonar_file), cv2.IMREAD_GRAYSCALE)
    if optical is None or polar is None:
        raise InputError("cannot read the frame image", file=optical_file if optical is None else sonar_file)
    geometry = spec.geometry(polar.shape[0])
    folder = "truth/optical" if labels == "truth" else "labels/optical"
    optical_boxes = read_yolo(
        bundle / folder / f"{Path(optical_file).stem}.txt", camera.width, camera.height, classes
    )
    sonar_boxes = read_yolo(
        bundle / "truth" / "sonar" / f"{Path(sonar_file).stem}.txt",
        geometry.n_beams,
        geometry.n_ranges,
        classes,
    )
    if max_range_m is not None and max_range_m < geometry.range_max_m:
        rows = int(np.searchsorted(geometry.ranges_m(), max_range_m)) + 1
        polar = polar[:rows]
        geometry = SonarGeometry(
            geometry.range_min_m,
            float(geometry.ranges_m()[rows - 1]),
            rows,
            geometry.bearings_deg,
            geometry.yaw_offset_deg,
        )
        sonar_boxes = [b for b in sonar_boxes if b.y0 < rows]
    if gain != 1.0:
        polar = np.clip(polar.astype(np.float32) * gain, 0, 255).astype(np.uint8)
    for box in optical_boxes:
        cv2.rectangle(
            optical, (int(box.x0), int(box.y0)), (int(box.x1) - 1, int(box.y1) - 1), COLOURS[box.label], 1
        )
    fan = cv2.cvtColor(polar_to_fan(polar, geometry), cv2.COLOR_GRAY2BGR)
    polar_bgr = cv2.cvtColor(polar, cv2.COLOR_GRAY2BGR)
    for box in sonar_boxes:
        cv2.rectangle(
            polar_bgr,
            (int(box.x0), int(box.y0)),
            (int(box.x1) - 1, int(box.y1) - 1),
            COLOURS[box.label],
            max(1, polar.shape[1] // 256),
        )
        u0, v0, u1, v1 = polar_box_to_fan(box.xyxy, geometry)
        cv2.rectangle(
            fan, (int(u0), int(v0)), (int(u1), int(v1)), COLOURS[box.label], max(1, polar.shape[1] // 256)
        )
    # Polar frames are shown with range increasing upwards, like the fan.
    polar_bgr = polar_bgr[::-1]

    def fit(image: np.ndarray) -> np.ndarray:
        scale = height_px / image.shape[0]
        return cv2.resize(
            image, (max(1, int(round(image.shape[1] * scale))), height_px), interpolation=cv2.INTER_AREA
        )

    gap = np.full((height_px, 6, 3), 255, np.uint8)
    return np.hstack([fit(optical), gap, fit(polar_bgr), gap, fit(fan)])
