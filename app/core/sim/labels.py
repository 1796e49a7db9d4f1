"""Labels from the truth: an optical detector's boxes (with its errors) and a human's sonar boxes."""

from __future__ import annotations

import numpy as np

from app.core.boxes import Box
from app.core.sim.config import CLASSES, SimConfig
from app.core.sim.optical import OpticalView

CONFUSABLE = {"pot": "pan", "pan": "pot"}


def _clip(
    box: tuple[float, float, float, float], width: int, height: int
) -> tuple[float, float, float, float] | None:
    x0, y0, x1, y1 = box
    x0, x1 = max(0.0, min(x0, x1)), min(float(width), max(x0, x1))
    y0, y1 = max(0.0, min(y0, y1)), min(float(height), max(y0, y1))
    if x1 - x0 < 1 or y1 - y0 < 1:
        return None
    return (x0, y0, x1, y1)


def optical_truth(views: list[OpticalView], labels: dict[int, str], width: int, height: int) -> list[Box]:
    """Exact projected boxes of the objects the water still lets through (green transmittance > 5 %)."""
    out = []
    for view in views:
        if view.pixels < 6 or view.transmittance < 0.05:
            continue
        out.append(Box(*view.box, labels[view.object_id]))
    return out


def detect(
    views: list[OpticalView],
    labels: dict[int, str],
    config: SimConfig,
    width: int,
    height: int,
    rng: np.random.Generator,
) -> list[Box]:
    """What a trained optical detector reports: jittered boxes, misses (more when faint or small),
    pot/pan confusions and occasional false boxes, each with a score."""
    boxes: list[Box] = []
    for view in views:
        x0, y0, x1, y1 = view.box
        size = min(x1 - x0, y1 - y0)
        contrast = np.clip((view.transmittance - 0.05) / 0.1, 0.0, 1.0)
        # A YOLO model trained on the survey (paper: mAP50 0.985) misses little but the tiniest or
        # faintest objects and some cut off by the frame's edge.
        small = np.clip((size - 2.0) / 6.0, 0.0, 1.0)
        p_detect = (1 - config.optical_miss_rate) * contrast * small * (0.9 if view.touches_border else 1.0)
        if rng.random() >= p_detect:
            continue
        w, h = x1 - x0, y1 - y0
        jitter = rng.normal(0.0, config.optical_jitter, 4) * np.array([w, h, w, h])
        clipped = _clip((x0 + jitter[0], y0 + jitter[1], x1 + jitter[2], y1 + jitter[3]), width, height)
        if clipped is None:
            continue
        label = labels[view.object_id]
        if label in CONFUSABLE and rng.random() < config.optical_confusion:
            label = CONFUSABLE[label]
        score = float(np.clip(0.55 + 0.4 * contrast * small + rng.normal(0, 0.05), 0.26, 0.99))
        boxes.append(Box(*clipped, label, round(score, 4)))
    for _ in range(int(rng.poisson(config.optical_false_rate))):
        w = rng.uniform(0.04, 0.2) * width
        h = w * rng.uniform(0.5, 1.5)
        x0 = rng.uniform(0, width - w)
        y0 = rng.uniform(0, max(height - h, 1.0))
        clipped = _clip((x0, y0, x0 + w, y0 + h), width, height)
        if clipped is not None:
            boxes.append(Box(*clipped, str(rng.choice(CLASSES)), round(float(rng.uniform(0.25, 0.6)), 4)))
    return boxes


def manual(
    truth: list[Box], config: SimConfig, width: int, height: int, rng: np.random.Generator
) -> list[Box]:
    """A careful human's sonar boxes: the truth with a pixel or two of hand jitter on each edge."""
    out = []
    for box in truth:
        # A labeller zooms in on small objects, so small boxes get proportionally smaller errors.
        scale = min(1.0, min(box.width, box.height) / 20.0)
        jitter = rng.normal(0.0, config.manual_jitter_px * max(scale, 0.25), 4)
        clipped = _clip(
            (box.x0 + jitter[0], box.y0 + jitter[1], box.x1 + jitter[2], box.y1 + jitter[3]), width, height
        )
        if clipped is None:
            continue
        x0, y0, x1, y1 = (float(round(v)) for v in clipped)
        out.append(Box(x0, y0, max(x1, x0 + 1), max(y1, y0 + 1), box.label))
    return out
