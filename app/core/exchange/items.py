"""Plain data passed to the exporters and returned by the importers (no database types)."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from app.core.boxes import Box
from app.core.errors import InputError
from app.core.geometry import SonarGeometry

Progress = Callable[[int, int], None]
"""Called as ``progress(done, total)`` while an export or import runs."""


@dataclass
class ExportItem:
    """One frame to export: its stored image, size, time and boxes (polar for sonar).

    ``boxes`` are the boxes chosen for the export (manual or automatic, as ``is_manual`` says).
    ``auto_boxes`` optionally carries the automatic boxes of a manually labelled frame, so a
    Label Studio export can show them as predictions beside the manual annotations.
    """

    stem: str
    image_path: Path
    width: int
    height: int
    timestamp_s: float
    boxes: list[Box]
    is_manual: bool = False
    geometry: SonarGeometry | None = None
    auto_boxes: list[Box] | None = None
    optical_path: Path | None = None


@dataclass
class ExportReport:
    """What an export wrote."""

    out: Path
    n_items: int
    n_boxes: int
    splits: dict[str, int] = field(default_factory=dict)
    boxes_per_class: dict[str, int] = field(default_factory=dict)
    n_groups: int = 0
    linked: int = 0
    copied: int = 0
    rendered: int = 0
    dropped_boxes: list[tuple[str, str]] = field(default_factory=list)
    version: str = ""
    elapsed_s: float = 0.0
    files: list[Path] = field(default_factory=list)

    @property
    def pairs_per_s(self) -> float:
        return self.n_items / self.elapsed_s if self.elapsed_s > 0 else math.inf

    def as_dict(self) -> dict[str, object]:
        return {
            "out": str(self.out),
            "n_items": self.n_items,
            "n_boxes": self.n_boxes,
            "splits": self.splits,
            "boxes_per_class": self.boxes_per_class,
            "n_groups": self.n_groups,
            "linked": self.linked,
            "copied": self.copied,
            "rendered": self.rendered,
            "dropped_boxes": [list(d) for d in self.dropped_boxes],
            "version": self.version,
            "elapsed_s": round(self.elapsed_s, 4),
            "files": [str(f) for f in self.files],
        }


@dataclass
class ImportReport:
    """Boxes read from an exchange file, by frame stem, and what could not be placed."""

    boxes_by_stem: dict[str, list[Box]] = field(default_factory=dict)
    matched: list[str] = field(default_factory=list)
    unmatched: list[tuple[str, str]] = field(default_factory=list)
    skipped_boxes: list[tuple[str, str]] = field(default_factory=list)

    @property
    def n_boxes(self) -> int:
        return sum(len(v) for v in self.boxes_by_stem.values())

    def as_dict(self) -> dict[str, object]:
        return {
            "n_boxes": self.n_boxes,
            "matched": self.matched,
            "unmatched": [{"name": n, "reason": r} for n, r in self.unmatched],
            "skipped_boxes": [{"name": n, "reason": r} for n, r in self.skipped_boxes],
        }


def check_classes(classes: Sequence[str]) -> list[str]:
    """The survey's class names, validated: non-empty, unique, no whitespace inside."""
    names = list(classes)
    if not names:
        raise InputError("the survey lists no classes", field="classes")
    if len(set(names)) != len(names):
        raise InputError(f"class names repeat: {names}", field="classes")
    for name in names:
        if not name or any(c.isspace() for c in name):
            raise InputError(f"class name {name!r} must be non-empty without spaces", field="classes")
    return names


def check_unique_stems(items: Sequence[ExportItem]) -> None:
    seen: set[str] = set()
    for item in items:
        if item.stem in seen:
            raise InputError(
                f"two frames share the name {item.stem!r}; export frames with unique names", field="stem"
            )
        seen.add(item.stem)


def clip_to_image(box: Box, width: float, height: float) -> Box | None:
    """The box clipped to the image, or None when nothing of it is left."""
    x0, y0 = min(max(box.x0, 0.0), width), min(max(box.y0, 0.0), height)
    x1, y1 = min(max(box.x1, 0.0), width), min(max(box.y1, 0.0), height)
    if not (x1 - x0 > 0 and y1 - y0 > 0):
        return None
    return Box(x0, y0, x1, y1, box.label, box.score)


def exportable(
    boxes: Iterable[Box], names: Sequence[str], width: float, height: float, *, stem: str,
    dropped: list[tuple[str, str]],
) -> Iterator[tuple[int, Box]]:
    """Each box an export writes, with its index in `boxes`, clipped to the image; a box of another
    class or wholly outside the image is noted in `dropped` instead."""
    for index, box in enumerate(boxes):
        if box.label not in names:
            dropped.append((stem, f"class {box.label!r} is not one of {list(names)}"))
            continue
        clipped = clip_to_image(box, width, height)
        if clipped is None:
            dropped.append((stem, f"box {box.xyxy} lies outside the image"))
            continue
        yield index, clipped


def stem_of(name: str) -> str:
    """File stem of a path or URL-ish name (last component without its extension)."""
    base = name.replace("\\", "/").rsplit("/", 1)[-1]
    return base.rsplit(".", 1)[0] if "." in base else base
