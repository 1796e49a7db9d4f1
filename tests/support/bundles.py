"""A tiny synthetic survey bundle (small frames, known objects) for fast server tests."""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path
from typing import Any

import cv2
import numpy as np

N_BEAMS = 64
N_RANGES = 200
RANGE_MAX_M = 10.0
FOV_DEG = 60.0
OPTICAL_W, OPTICAL_H = 160, 120
CLASSES = ["person", "pot", "pan"]
# The object (a pot at 5 m): sonar columns and rows, and the optical box over the same azimuth.
OBJECT_COLS = (35, 42)
OBJECT_ROWS = (100, 108)  # 0.4 m of range at 0.05 m per row: the size of the pot
OPTICAL_BOX = (88.0, 50.0, 104.0, 70.0)


def camera_json() -> dict[str, float | int | list[float]]:
    fx = (OPTICAL_W / 2) / math.tan(math.radians(FOV_DEG / 2))
    return {
        "width": OPTICAL_W,
        "height": OPTICAL_H,
        "fx": fx,
        "fy": fx,
        "cx": OPTICAL_W / 2,
        "cy": OPTICAL_H / 2,
        "dist": [0.0, 0.0, 0.0, 0.0, 0.0],
    }


def sonar_frame(rng: np.random.Generator, with_object: bool = True) -> np.ndarray:
    image = np.clip(rng.normal(20, 3, (N_RANGES, N_BEAMS)), 0, 255)
    if with_object:
        (c0, c1), (r0, r1) = OBJECT_COLS, OBJECT_ROWS
        image[r0:r1, c0:c1] = 220
    return image.astype(np.uint8)


def yolo_line(class_id: int, box: tuple[float, float, float, float], width: int, height: int) -> str:
    x0, y0, x1, y1 = box
    return (
        f"{class_id} {(x0 + x1) / 2 / width:.6f} {(y0 + y1) / 2 / height:.6f} {(x1 - x0) / width:.6f} "
        f"{(y1 - y0) / height:.6f}"
    )


def make_bundle(
    root: Path, n_pairs: int = 6, *, seed: int = 0, manual_every: int = 2, unpaired: int = 1
) -> Path:
    """Write a bundle folder: `n_pairs` paired sonar frames plus `unpaired` sonar-only frames."""
    rng = np.random.default_rng(seed)
    for folder in ("optical", "sonar", "labels/optical", "labels/sonar"):
        (root / folder).mkdir(parents=True, exist_ok=True)
    (root / "survey.json").write_text(json.dumps({"name": "tiny survey", "classes": CLASSES}))
    (root / "camera.json").write_text(json.dumps(camera_json()))
    (root / "sonar.json").write_text(
        json.dumps(
            {
                "range_min_m": 0.0,
                "range_max_m": RANGE_MAX_M,
                "fov_deg": FOV_DEG,
                "n_beams": N_BEAMS,
                "spacing": "uniform",
            }
        )
    )
    optical_rows, sonar_rows = ["file,timestamp"], ["file,timestamp"]
    for i in range(n_pairs):
        t_s = 100.0 + i * 0.1
        optical_name, sonar_name = f"o_{i:04d}.png", f"s_{i:04d}.png"
        optical = np.full((OPTICAL_H, OPTICAL_W, 3), 60 + i % 100, np.uint8)
        x0, y0, x1, y1 = (int(v) for v in OPTICAL_BOX)
        optical[y0:y1, x0:x1] = 200
        cv2.imwrite(str(root / "optical" / optical_name), optical)
        cv2.imwrite(str(root / "sonar" / sonar_name), sonar_frame(rng))
        optical_rows.append(f"{optical_name},{t_s + 0.01:.3f}")
        sonar_rows.append(f"{sonar_name},{t_s:.3f}")
        (root / "labels/optical" / f"o_{i:04d}.txt").write_text(
            yolo_line(1, OPTICAL_BOX, OPTICAL_W, OPTICAL_H) + "\n"
        )
        if manual_every and i % manual_every == 0:
            box = (OBJECT_COLS[0], OBJECT_ROWS[0], OBJECT_COLS[1], OBJECT_ROWS[1])
            (root / "labels/sonar" / f"s_{i:04d}.txt").write_text(yolo_line(1, box, N_BEAMS, N_RANGES) + "\n")
    for j in range(unpaired):
        name = f"s_late_{j:02d}.png"
        cv2.imwrite(str(root / "sonar" / name), sonar_frame(rng, with_object=False))
        sonar_rows.append(f"{name},{500.0 + j:.3f}")
    (root / "optical" / "frames.csv").write_text("\n".join(optical_rows) + "\n")
    (root / "sonar" / "frames.csv").write_text("\n".join(sonar_rows) + "\n")
    return root


def zip_folder(folder: Path, out: Path) -> Path:
    with zipfile.ZipFile(out, "w", zipfile.ZIP_STORED) as archive:
        for path in sorted(folder.rglob("*")):
            if path.is_file():
                archive.write(path, path.relative_to(folder).as_posix())
    return out


def labels_per_pair(session: Any, survey_id: int) -> tuple[dict[int, int], set[int], dict[int, int]]:
    """After an auto-label job: automatic boxes per pair, the survey's pair ids, and transfer
    outcomes per pair (a chunk run twice would show as a pair with two)."""
    from sqlmodel import func, select

    from app.models import Box, BoxSource, Pair, TransferOutcome

    per_pair = dict(
        session.exec(
            select(Box.pair_id, func.count())
            .where(Box.survey_id == survey_id, Box.source == BoxSource.auto)
            .group_by(Box.pair_id)
        ).all()
    )
    pair_ids = set(session.exec(select(Pair.id).where(Pair.survey_id == survey_id)).all())
    outcomes = dict(
        session.exec(select(TransferOutcome.pair_id, func.count()).group_by(TransferOutcome.pair_id)).all()
    )
    return per_pair, pair_ids, outcomes
