"""Small synthetic sonar frames with boxes, written as PNG files, and box comparisons."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from app.core.boxes import Box
from app.core.exchange import ExportItem
from app.core.geometry import SonarGeometry, bearing_table_deg

CLASSES = ["person", "pot", "pan"]
WIDTH, HEIGHT = 64, 96  # beams x range rows


def make_items(
    folder: Path, n: int = 12, *, seed: int = 0, frame_gap_s: float = 0.1, manual_every: int = 0
) -> list[ExportItem]:
    """``n`` frames at ``frame_gap_s`` spacing with 0-3 boxes each, some at the image edge."""
    rng = np.random.default_rng(seed)
    geometry = SonarGeometry(0.0, 20.0, HEIGHT, bearing_table_deg(90.0, WIDTH, "sine"))
    folder.mkdir(parents=True, exist_ok=True)
    items = []
    for i in range(n):
        image = rng.integers(0, 60, (HEIGHT, WIDTH), dtype=np.uint8)
        boxes = []
        for k in range(int(rng.integers(0, 4))):
            x0 = float(rng.integers(0, WIDTH - 12))
            y0 = float(rng.integers(5, HEIGHT - 15))
            w, h = float(rng.integers(3, 12)), float(rng.integers(4, 15))
            if k == 0 and i % 5 == 0:
                x0 = 0.0  # touches the left edge
            image[int(y0) : int(y0 + h), int(x0) : int(x0 + w)] = 220
            score = float(np.round(rng.uniform(0.3, 1.0), 4))
            boxes.append(Box(x0, y0, x0 + w, y0 + h, CLASSES[int(rng.integers(0, 3))], score))
        path = folder / f"sonar_{i:04d}.png"
        cv2.imwrite(str(path), image)
        manual = bool(manual_every) and i % manual_every == 0
        items.append(
            ExportItem(
                stem=path.stem,
                image_path=path,
                width=WIDTH,
                height=HEIGHT,
                timestamp_s=100.0 + i * frame_gap_s,
                boxes=boxes,
                is_manual=manual,
                geometry=geometry,
            )
        )
    return items


def frames_of(items: list[ExportItem]) -> dict[str, tuple[int, int]]:
    return {it.stem: (it.width, it.height) for it in items}


def assert_same_boxes(expected: list[Box], got: list[Box], tol_px: float = 1.0) -> None:
    """Same boxes (order-free) within ``tol_px`` on every edge, same classes."""
    assert len(got) == len(expected), (expected, got)
    remaining = list(got)
    for e in expected:
        best = min(
            remaining,
            key=lambda g: (
                max(abs(a - b) for a, b in zip(e.xyxy, g.xyxy, strict=True))
                + (0 if g.label == e.label else 1e9)
            ),
        )
        assert best.label == e.label
        assert max(abs(a - b) for a, b in zip(e.xyxy, best.xyxy, strict=True)) <= tol_px, (e, best)
        remaining.remove(best)
