"""Boxes in pixel-edge coordinates and YOLO label files.

A box ``x0, y0, x1, y1`` covers columns [x0, x1) and rows [y0, y1). YOLO lines are
``class_id cx cy w h [score]`` normalised to the image they belong to.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from app.core.errors import InputError, Problem


@dataclass(frozen=True)
class Box:
    x0: float
    y0: float
    x1: float
    y1: float
    label: str
    score: float | None = None

    @property
    def width(self) -> float:
        return self.x1 - self.x0

    @property
    def height(self) -> float:
        return self.y1 - self.y0

    @property
    def area(self) -> float:
        return max(0.0, self.width) * max(0.0, self.height)

    @property
    def xyxy(self) -> tuple[float, float, float, float]:
        return (self.x0, self.y0, self.x1, self.y1)

    def with_label(self, label: str) -> Box:
        return replace(self, label=label)

    def as_dict(self) -> dict[str, object]:
        out = asdict(self)
        out["class"] = out.pop("label")
        return out


def validate_box(box: Box, width: int, height: int, *, where: str = "box") -> None:
    """Raise an InputError for NaN, reversed, empty or out-of-image boxes."""
    values = box.xyxy
    if not all(math.isfinite(v) for v in values):
        raise InputError(f"{where}: coordinates must be finite numbers, got {values}")
    if box.x1 <= box.x0 or box.y1 <= box.y0:
        raise InputError(f"{where}: reversed or empty box {values}; need x0 < x1 and y0 < y1")
    if box.x1 <= 0 or box.y1 <= 0 or box.x0 >= width or box.y0 >= height:
        raise InputError(f"{where}: box {values} lies outside the {width}x{height} image")


def iou(a: Sequence[float], b: Sequence[float]) -> float:
    """Intersection over union of two ``x0, y0, x1, y1`` boxes (0 when either is empty)."""
    ix = min(a[2], b[2]) - max(a[0], b[0])
    iy = min(a[3], b[3]) - max(a[1], b[1])
    if ix <= 0 or iy <= 0:
        return 0.0
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def to_yolo_line(box: Box, width: int, height: int, class_names: Sequence[str]) -> str:
    class_id = class_names.index(box.label)
    cx = (box.x0 + box.x1) / 2 / width
    cy = (box.y0 + box.y1) / 2 / height
    w = (box.x1 - box.x0) / width
    h = (box.y1 - box.y0) / height
    line = f"{class_id} {cx:.6f} {cy:.6f} {w:.6f} {h:.6f}"
    if box.score is not None:
        line += f" {box.score:.4f}"
    return line


def write_yolo(path: Path, boxes: Iterable[Box], width: int, height: int, class_names: Sequence[str]) -> None:
    lines = [to_yolo_line(b, width, height, class_names) for b in boxes]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(line + "\n" for line in lines))


def parse_yolo(text: str, width: int, height: int, class_names: Sequence[str], *, file: str) -> list[Box]:
    """Parse YOLO label lines, collecting every problem with its line number."""
    boxes: list[Box] = []
    problems: list[Problem] = []
    for line_no, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) not in (5, 6):
            problems.append(
                Problem(
                    f"expected 'class_id cx cy w h [score]', got {len(parts)} fields", file=file, line=line_no
                )
            )
            continue
        try:
            class_id = int(parts[0])
            values = [float(p) for p in parts[1:]]
        except ValueError:
            problems.append(Problem(f"not numbers: {line!r}", file=file, line=line_no))
            continue
        if not 0 <= class_id < len(class_names):
            problems.append(
                Problem(
                    f"unknown class id {class_id}; survey.json lists {len(class_names)} classes "
                    f"({', '.join(class_names)})",
                    file=file,
                    line=line_no,
                )
            )
            continue
        if not all(math.isfinite(v) for v in values):
            problems.append(Problem("values must be finite", file=file, line=line_no))
            continue
        cx, cy, w, h = values[:4]
        if w <= 0 or h <= 0 or w > 1.0001 or h > 1.0001 or not (0 <= cx <= 1 and 0 <= cy <= 1):
            problems.append(
                Problem(
                    f"box {cx, cy, w, h} is not a normalised box inside the image (0..1)",
                    file=file,
                    line=line_no,
                )
            )
            continue
        score = values[4] if len(values) == 5 else None
        boxes.append(
            Box(
                max(0.0, (cx - w / 2) * width),
                max(0.0, (cy - h / 2) * height),
                min(float(width), (cx + w / 2) * width),
                min(float(height), (cy + h / 2) * height),
                class_names[class_id],
                score,
            )
        )
    if problems:
        raise InputError(problems)
    return boxes


def read_yolo(
    path: Path, width: int, height: int, class_names: Sequence[str], *, name: str | None = None
) -> list[Box]:
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise InputError("label file is not UTF-8 text", file=name or path.name) from None
    return parse_yolo(text, width, height, class_names, file=name or path.name)
