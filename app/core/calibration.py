"""Camera calibration from checkerboard images (OpenCV), with the RMS reprojection error."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from app.core.errors import InputError
from app.core.optics import CameraModel


@dataclass
class CalibrationResult:
    camera: CameraModel
    rms_px: float  # RMS reprojection error over all corners
    n_views: int  # images where the board was found
    used: list[str]
    rejected: list[str]  # images where no board was found

    def as_dict(self) -> dict[str, object]:
        return {
            "camera": self.camera.to_json(),
            "rms_px": self.rms_px,
            "n_views": self.n_views,
            "used": self.used,
            "rejected": self.rejected,
        }


def board_points(cols: int, rows: int, square_m: float) -> np.ndarray:
    """Inner-corner positions on the board plane (z = 0), in OpenCV's row-major corner order."""
    grid = np.zeros((rows * cols, 3), np.float32)
    grid[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_m
    return grid


def find_corners(image: np.ndarray, cols: int, rows: int) -> np.ndarray | None:
    """Sub-pixel inner corners of the board, or None when the board is not found."""
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if grey.dtype != np.uint8:
        grey = cv2.convertScaleAbs(grey, alpha=255.0 / max(float(grey.max()), 1.0))
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(grey, (cols, rows), flags=flags)
    if not found:
        return None
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
    return cv2.cornerSubPix(grey, corners, (5, 5), (-1, -1), criteria)


def calibrate(
    images: Sequence[tuple[str, np.ndarray]],
    board: dict[str, float],
    *,
    progress: Callable[[int, int], None] | None = None,
) -> CalibrationResult:
    """Calibrate a Brown-Conrady camera (k1, k2, p1, p2, k3) from named checkerboard images."""
    cols, rows, square = int(board["cols"]), int(board["rows"]), float(board["square_m"])
    pattern = board_points(cols, rows, square)
    object_points: list[np.ndarray] = []
    image_points: list[np.ndarray] = []
    used: list[str] = []
    rejected: list[str] = []
    size: tuple[int, int] | None = None
    for index, (name, image) in enumerate(images):
        height, width = image.shape[:2]
        if size is None:
            size = (width, height)
        elif size != (width, height):
            raise InputError(
                f"image is {width}x{height}, but the first calibration image is {size[0]}x{size[1]}",
                file=name,
            )
        corners = find_corners(image, cols, rows)
        if corners is None:
            rejected.append(name)
        else:
            object_points.append(pattern)
            image_points.append(corners)
            used.append(name)
        if progress:
            progress(index + 1, len(images))
    if size is None:
        raise InputError("no calibration images", file="calibration/")
    if len(used) < 3:
        raise InputError(
            f"the {cols}x{rows} inner-corner board was found in {len(used)} of {len(images)} images; "
            "calibration needs at least 3 views (check cols/rows in board.json)",
            file="calibration/board.json",
        )
    rms, matrix, dist, _, _ = cv2.calibrateCamera(object_points, image_points, size, None, None)
    coeffs = [float(v) for v in np.asarray(dist).ravel()[:5]] + [0.0] * max(0, 5 - np.asarray(dist).size)
    camera = CameraModel(
        size[0],
        size[1],
        float(matrix[0, 0]),
        float(matrix[1, 1]),
        float(matrix[0, 2]),
        float(matrix[1, 2]),
        (coeffs[0], coeffs[1], coeffs[2], coeffs[3], coeffs[4]),
    )
    return CalibrationResult(camera, float(rms), len(used), used, rejected)


def calibrate_folder(
    folder: Path,
    board: dict[str, float],
    names: Sequence[str] | None = None,
    *,
    progress: Callable[[int, int], None] | None = None,
) -> CalibrationResult:
    """Calibrate from the images of a folder (``names`` relative to it; default: every image)."""
    folder = Path(folder)
    if names is None:
        names = sorted(
            p.name
            for p in folder.iterdir()
            if p.suffix.lower() in (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
        )
    images: list[tuple[str, np.ndarray]] = []
    for name in names:
        data = np.fromfile(str(folder / name), dtype=np.uint8)
        image = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE) if data.size else None
        if image is None:
            raise InputError("cannot decode the image", file=f"calibration/{name}")
        images.append((f"calibration/{name}", image))
    return calibrate(images, board, progress=progress)


def write_camera_json(camera: CameraModel, path: Path) -> None:
    """Write camera.json atomically (temp file, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(handle, "w", encoding="utf-8") as out:
            json.dump(camera.to_json(), out, indent=2)
            out.write("\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
