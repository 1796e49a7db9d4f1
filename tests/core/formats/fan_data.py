"""Synthetic fan-image data sets: fan images, class masks and box files drawn from polar sectors.

The fan is drawn here from its own geometry (range and bearing of each pixel centre seen from the
apex), not through the converter's maps, so a test compares the converter with an independent
rendering.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

WIDTH, HEIGHT = 160, 200
APEX = (80.0, 230.0)
M_PER_PX = 0.02
NEAR_PX, FAR_PX = 40.0, 200.0  # 0.8 - 4.0 m
BEARINGS = (-20.0, 20.0)
N_BEAMS = 64
CLASSES = ["bottle", "can", "tire", "wall"]  # mask values 1..4

GEOMETRY = {
    "apex_px": list(APEX),
    "bearing_min_deg": BEARINGS[0],
    "bearing_max_deg": BEARINGS[1],
    "n_beams": N_BEAMS,
    "near_px": NEAR_PX,
    "far_px": FAR_PX,
    "m_per_px": M_PER_PX,
}
GEOMETRY_ARGS = [
    "--apex",
    f"{APEX[0]},{APEX[1]}",
    "--bearings",
    f"{BEARINGS[0]}:{BEARINGS[1]}",
    "--beams",
    str(N_BEAMS),
    "--near-px",
    str(NEAR_PX),
    "--far-px",
    str(FAR_PX),
    "--m-per-px",
    str(M_PER_PX),
]


@dataclass(frozen=True)
class Sector:
    label: str
    range_m: tuple[float, float]
    bearing_deg: tuple[float, float]
    pad_px: int = 0  # how much looser than the object its fan box is drawn
    level: int = 220


OBJECTS = [
    Sector("can", (2.0, 2.4), (-8.0, -3.0), pad_px=6),
    Sector("tire", (3.0, 3.3), (5.0, 12.0)),
    Sector("wall", (3.8, 3.95), (-18.0, 18.0), level=180),
]


def pixel_polar(m_per_px: tuple[float, float] = (M_PER_PX, M_PER_PX)) -> tuple[np.ndarray, np.ndarray]:
    """Range (m) and bearing (deg) of every fan pixel centre (x and y pixel sizes may differ)."""
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH].astype(np.float64)
    x_m = (u + 0.5 - APEX[0]) * m_per_px[0]
    y_m = (APEX[1] - (v + 0.5)) * m_per_px[1]
    return np.hypot(x_m, y_m), np.degrees(np.arctan2(x_m, y_m))


def draw(
    objects: list[Sector], seed: int, m_per_px: tuple[float, float] = (M_PER_PX, M_PER_PX)
) -> tuple[np.ndarray, np.ndarray, list[tuple[Sector, tuple[int, ...]]]]:
    """Fan image, class mask and each object's fan box (x0, y0, x1, y1 pixel edges)."""
    rng = np.random.default_rng(seed)
    range_m, bearing = pixel_polar(m_per_px)
    inside_fan = (range_m >= NEAR_PX * M_PER_PX) & (range_m <= FAR_PX * M_PER_PX) & (np.abs(bearing) <= 20.3)
    image = np.where(inside_fan, rng.normal(25, 6, range_m.shape), 0).clip(0, 255)
    mask = np.zeros(range_m.shape, np.uint8)
    boxes = []
    for obj in objects:
        hit = (
            (range_m >= obj.range_m[0])
            & (range_m <= obj.range_m[1])
            & (bearing >= obj.bearing_deg[0])
            & (bearing <= obj.bearing_deg[1])
        )
        image[hit] = obj.level
        mask[hit] = CLASSES.index(obj.label) + 1
        vs, us = np.nonzero(hit)
        p = obj.pad_px
        box = (
            max(int(us.min()) - p, 0),
            max(int(vs.min()) - p, 0),
            min(int(us.max()) + 1 + p, WIDTH),
            min(int(vs.max()) + 1 + p, HEIGHT),
        )
        boxes.append((obj, box))
    return image.astype(np.uint8), mask, boxes


def voc_xml(name: str, boxes: list[tuple[Sector, tuple[int, ...]]], *, xywh: bool = True) -> str:
    parts = [
        '<?xml version="1.0" ?>',
        "<annotation>",
        f"\t<filename>{name}</filename>",
        f"\t<size>\n\t\t<width>{WIDTH}</width>\n\t\t<height>{HEIGHT}</height>\n\t\t<depth>1</depth>\n\t</size>",
    ]
    for obj, (x0, y0, x1, y1) in boxes:
        if xywh:
            inner = f"<x>{x0}</x>\n\t\t\t<y>{y0}</y>\n\t\t\t<w>{x1 - x0}</w>\n\t\t\t<h>{y1 - y0}</h>"
        else:
            sep = "\n\t\t\t"
            inner = f"<xmin>{x0}</xmin>{sep}<ymin>{y0}</ymin>{sep}<xmax>{x1}</xmax>{sep}<ymax>{y1}</ymax>"
        parts.append(
            f"\t<object>\n\t\t<name>{obj.label}</name>\n\t\t<bndbox>\n\t\t\t{inner}\n\t\t</bndbox>\n\t</object>"
        )
    parts.append("</annotation>")
    return "\n".join(parts) + "\n"


def write_dataset(
    root: Path,
    n_frames: int = 3,
    *,
    objects: list[Sector] | None = None,
    start: int = 0,
    m_per_px: tuple[float, float] = (M_PER_PX, M_PER_PX),
) -> dict[str, Path]:
    """Images/, Masks/, BoxAnnotations/ (VOC, x y w h), coco.json and Yolo/ for frames start.. ."""
    objects = OBJECTS if objects is None else objects
    folders = {k: root / k for k in ("Images", "Masks", "BoxAnnotations", "Yolo")}
    for folder in folders.values():
        folder.mkdir(parents=True, exist_ok=True)
    coco: dict[str, list[dict[str, object]]] = {
        "images": [],
        "annotations": [],
        "categories": [{"id": i + 1, "name": c} for i, c in enumerate(CLASSES)],
    }
    for number in range(start, start + n_frames):
        stem = f"fan-{number}"
        image, mask, boxes = draw(objects, seed=number, m_per_px=m_per_px)
        cv2.imwrite(str(folders["Images"] / f"{stem}.png"), image)
        cv2.imwrite(str(folders["Masks"] / f"{stem}.png"), mask)
        (folders["BoxAnnotations"] / f"{stem}.xml").write_text(voc_xml(f"{stem}.png", boxes))
        coco["images"].append({"id": number, "file_name": f"{stem}.png", "width": WIDTH, "height": HEIGHT})
        lines = []
        for obj, (x0, y0, x1, y1) in boxes:
            coco["annotations"].append(
                {
                    "id": len(coco["annotations"]),
                    "image_id": number,
                    "category_id": CLASSES.index(obj.label) + 1,
                    "bbox": [x0, y0, x1 - x0, y1 - y0],
                }
            )
            lines.append(
                f"{CLASSES.index(obj.label)} {(x0 + x1) / 2 / WIDTH} {(y0 + y1) / 2 / HEIGHT} "
                f"{(x1 - x0) / WIDTH} {(y1 - y0) / HEIGHT}"
            )
        (folders["Yolo"] / f"{stem}.txt").write_text("\n".join(lines) + "\n")
    coco_path = root / "coco.json"
    coco_path.write_text(json.dumps(coco))
    return {**folders, "coco": coco_path}


def expected_polar_box(obj: Sector) -> tuple[float, float, float, float]:
    """The polar box (pixel edges) of a sector on the converter's grid: one row per fan pixel of range."""
    n_ranges = int(round(FAR_PX - NEAR_PX)) + 1
    step_m = (FAR_PX - NEAR_PX) * M_PER_PX / (n_ranges - 1)
    beam_step = (BEARINGS[1] - BEARINGS[0]) / (N_BEAMS - 1)
    # Rows and columns whose centre lies inside the sector.
    r0 = math.ceil((obj.range_m[0] - NEAR_PX * M_PER_PX) / step_m - 1e-9)
    r1 = math.floor((obj.range_m[1] - NEAR_PX * M_PER_PX) / step_m + 1e-9)
    c0 = math.ceil((obj.bearing_deg[0] - BEARINGS[0]) / beam_step - 1e-9)
    c1 = math.floor((obj.bearing_deg[1] - BEARINGS[0]) / beam_step + 1e-9)
    return float(c0), float(r0), float(c1 + 1), float(r1 + 1)
