"""Folders of fan (cartesian) sonar images with boxes and masks, converted to a sonar-only bundle.

Exported sonar images (a vendor viewer's screenshots, a published data set) are fans: the sonar
sits at an apex pixel, range grows away from it and bearing turns around it. The engine works on
polar frames (row = range, column = beam), so each fan image is resampled with ``cv2.remap`` onto
the polar grid its fan geometry gives, and each box drawn on the fan becomes a polar box:

- with a per-pixel class mask: the polar extent of the object's own mask pixels (its class's value)
  inside its box, sampled on the same polar grid as the frame (nearest neighbour);
- without one (or when no mask pixel of its class lies in the box): the polar box that covers the
  fan box.

Fan pixel coordinates are pixel edges, as everywhere in the project: pixel (row v, column u) has
its centre at (u + 0.5, v + 0.5). Boxes come as Pascal VOC XML (``xmin ymin xmax ymax``, or the
``x y w h`` variant), one COCO JSON file or YOLO text files, all in fan pixels. The output is a
sonar-only bundle: survey.json, sonar.json, sonar/ PNG frames + frames.csv, truth/sonar/ YOLO boxes
and sensor.json; no camera.json, no optical/ (docs/formats.md, "Fan-image data sets").
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import tempfile
import xml.parsers.expat
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from app.core.boxes import Box, parse_yolo, to_yolo_line
from app.core.errors import InputError, Problem
from app.core.geometry import (
    FanLayout,
    SonarGeometry,
    bearing_table_deg,
    fan_box_to_polar,
    fan_layout,
    read_json,
)

FAN_FORMAT = "fan-images"
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
BOX_FORMATS = ("voc", "coco", "yolo")
# A frame whose drawn (non-zero) area overlaps the geometry's sector less than this (IOU) was
# drawn with another fan: another sonar set-up, or the geometry is off. Frames of one set-up
# score 0.996-0.998 on the ARIS water-tank set, frames of its other set-up 0.86.
FAN_MATCH_IOU = 0.95
Progress = Callable[[str, int, int | None], None]


# --- geometry ------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class FanGeometry:
    """Where the polar grid lies in the fan images.

    ``apex_px``: the sonar's position (x right, y down) in fan pixel-edge coordinates, which may lie
    outside the image (below it, for most exports). ``bearings_deg``: the beam centres, ascending
    (negative = port = left in the image). ``near_px``/``far_px``: the ranges of the first and last
    polar row, in fan pixels from the apex along the boresight (image rows). ``m_per_px``: metres per
    fan pixel across and along the image, (x, y); they differ when an export stretched the fan to
    fit its image. ``n_ranges``: rows of the polar frame.

    Stretched fans are handled through an unstretched view of the image, whose pixels are
    ``m_per_px[1]`` square: column u of the image is column ``ax + (u - ax) * mx / my`` there.
    """

    apex_px: tuple[float, float]
    bearings_deg: np.ndarray
    near_px: float
    far_px: float
    m_per_px: tuple[float, float]
    n_ranges: int

    def sonar_geometry(self) -> SonarGeometry:
        return SonarGeometry(
            self.near_px * self.m_per_px[1],
            self.far_px * self.m_per_px[1],
            self.n_ranges,
            np.asarray(self.bearings_deg, dtype=np.float64),
        )

    def layout(self, width_px: int, height_px: int) -> FanLayout:
        """The unstretched view's placement: metres (x starboard, y forward) <-> its pixel edges."""
        x, y = self.apex_px
        step = self.m_per_px[1]
        return FanLayout(1.0 / step, width_px, height_px, -x * step, y * step)

    def unstretched_u(self, u: np.ndarray | float) -> np.ndarray:
        """Image column (pixel edges) -> column of the unstretched view."""
        ax = self.apex_px[0]
        return ax + (np.asarray(u, dtype=np.float64) - ax) * (self.m_per_px[0] / self.m_per_px[1])

    def image_u(self, u: np.ndarray | float) -> np.ndarray:
        """Column of the unstretched view -> image column (pixel edges)."""
        ax = self.apex_px[0]
        return ax + (np.asarray(u, dtype=np.float64) - ax) * (self.m_per_px[1] / self.m_per_px[0])

    def as_json(self) -> dict[str, Any]:
        return {
            "apex_px": [float(self.apex_px[0]), float(self.apex_px[1])],
            "bearings_deg": [round(float(b), 9) for b in self.bearings_deg],
            "near_px": float(self.near_px),
            "far_px": float(self.far_px),
            "m_per_px": [float(self.m_per_px[0]), float(self.m_per_px[1])],
            "n_ranges": int(self.n_ranges),
        }


GEOMETRY_KEYS = (
    "apex_px",
    "bearings_deg",
    "bearing_min_deg",
    "bearing_max_deg",
    "n_beams",
    "spacing",
    "near_px",
    "far_px",
    "m_per_px",
    "n_ranges",
)
# How a user gives each setting on the command line, for the messages.
CLI_NAMES = {
    "apex_px": "--apex X,Y",
    "bearings_deg": '"bearings_deg" in --geometry',
    "bearing_min_deg": "--bearings MIN:MAX",
    "bearing_max_deg": "--bearings MIN:MAX",
    "n_beams": "--beams N",
    "spacing": "--spacing uniform|sine",
    "near_px": "--near-px",
    "far_px": "--far-px",
    "m_per_px": "--m-per-px",
    "n_ranges": "--range-rows",
}


def fan_geometry(options: dict[str, Any], *, geometry_file: Path | None = None) -> FanGeometry:
    """Build and check the fan geometry from a geometry JSON file and options that override it.

    ``options`` holds the command-line values (None = not given) under the keys of
    ``GEOMETRY_KEYS``. Every problem names the setting and how to give it.
    """
    values: dict[str, Any] = {}
    source: dict[str, str | None] = {}
    file_name = geometry_file.name if geometry_file is not None else None
    if geometry_file is not None:
        data = read_json(geometry_file)
        if not isinstance(data, dict):
            raise InputError("expected a JSON object", file=file_name)
        unknown = sorted(set(data) - set(GEOMETRY_KEYS) - {"comment", "name"})
        if unknown:
            raise InputError(
                f"unknown setting(s) {', '.join(unknown)}; known: {', '.join(GEOMETRY_KEYS)}",
                file=file_name,
                field=unknown[0],
            )
        for key, value in data.items():
            values[key] = value
            source[key] = file_name
    for key, value in options.items():
        if value is not None:
            values[key] = value
            source[key] = None
    problems: list[Problem] = []

    def problem(key: str, message: str) -> None:
        problems.append(Problem(message, file=source.get(key), field=key))

    def missing(key: str) -> None:
        problems.append(
            Problem(
                f'missing; give {CLI_NAMES[key]} or "{key}" in a --geometry JSON file',
                file=file_name,
                field=key,
            )
        )

    def number(key: str, *, positive: bool = False) -> float | None:
        if key not in values:
            missing(key)
            return None
        value = values[key]
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            problem(key, f"must be a finite number, got {value!r}")
            return None
        if positive and value <= 0:
            problem(key, f"must be positive, got {value!r}")
            return None
        return float(value)

    apex: tuple[float, float] | None = None
    if "apex_px" not in values:
        missing("apex_px")
    else:
        raw = values["apex_px"]
        if (
            not isinstance(raw, list | tuple)
            or len(raw) != 2
            or not all(
                isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in raw
            )
        ):
            problem("apex_px", f"must be two numbers [x, y] in fan pixels, got {raw!r}")
        else:
            apex = (float(raw[0]), float(raw[1]))
    near = number("near_px")
    far = number("far_px", positive=True)
    if near is not None and far is not None and not 0 <= near < far:
        problem("far_px", f"need 0 <= near_px < far_px, got {near} and {far}")
        far = None
    m_per_px: tuple[float, float] | None = None
    if "m_per_px" not in values:
        missing("m_per_px")
    else:
        raw = values["m_per_px"]
        pair = list(raw) if isinstance(raw, list | tuple) else [raw, raw]
        if len(pair) != 2 or not all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v > 0
            for v in pair
        ):
            problem("m_per_px", f"must be a positive number, or [x, y] for stretched fans, got {raw!r}")
        else:
            m_per_px = (float(pair[0]), float(pair[1]))

    bearings: np.ndarray | None = None
    if "bearings_deg" in values:
        raw = values["bearings_deg"]
        try:
            table = np.asarray(raw, dtype=np.float64)
        except (TypeError, ValueError):
            table = np.zeros(0)
        if table.ndim != 1 or table.size < 2 or not np.all(np.isfinite(table)):
            problem("bearings_deg", "must be a list of at least 2 beam bearings in degrees")
        elif not np.all(np.diff(table) > 0):
            problem("bearings_deg", "must ascend strictly (port, left in the image, first)")
        else:
            bearings = table
    else:
        lo, hi = number("bearing_min_deg"), number("bearing_max_deg")
        n_beams = values.get("n_beams")
        if n_beams is None:
            missing("n_beams")
        elif isinstance(n_beams, bool) or not isinstance(n_beams, int) or n_beams < 2:
            problem("n_beams", f"must be an integer >= 2, got {n_beams!r}")
            n_beams = None
        spacing = values.get("spacing", "uniform")
        if spacing not in ("uniform", "sine"):
            problem("spacing", f"must be 'uniform' or 'sine', got {spacing!r}")
        elif lo is not None and hi is not None and n_beams is not None:
            if not -90 < lo < hi < 90:
                problem(
                    "bearing_max_deg", f"need -90 < bearing_min_deg < bearing_max_deg < 90, got {lo}, {hi}"
                )
            elif spacing == "uniform":
                bearings = np.linspace(lo, hi, n_beams)
            elif not math.isclose(lo, -hi):
                problem(
                    "spacing", "'sine' spacing needs a symmetric sector (bearing_min_deg = -bearing_max_deg)"
                )
            else:
                bearings = bearing_table_deg(hi - lo, n_beams, "sine")
    n_ranges = values.get("n_ranges")
    if n_ranges is None and near is not None and far is not None:
        n_ranges = int(round(far - near)) + 1  # one polar row per fan pixel along a beam
    elif n_ranges is not None and (
        isinstance(n_ranges, bool) or not isinstance(n_ranges, int) or n_ranges < 2
    ):
        problem("n_ranges", f"must be an integer >= 2, got {n_ranges!r}")
    if problems:
        raise InputError(problems)
    assert apex is not None and near is not None and far is not None and m_per_px is not None
    assert bearings is not None and isinstance(n_ranges, int)
    return FanGeometry(apex, bearings, near, far, m_per_px, n_ranges)


@dataclass(frozen=True)
class FanSampler:
    """The ``cv2.remap`` maps from one fan image size onto the polar grid."""

    fan: FanGeometry
    width_px: int
    height_px: int
    geometry: SonarGeometry
    layout: FanLayout
    map_x: np.ndarray
    map_y: np.ndarray
    _cache: dict[str, np.ndarray] = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def build(cls, fan: FanGeometry, width_px: int, height_px: int) -> FanSampler:
        geometry = fan.sonar_geometry()
        layout = fan.layout(width_px, height_px)
        rows, cols = np.mgrid[0 : geometry.n_ranges, 0 : geometry.n_beams].astype(np.float64)
        range_m = np.asarray(geometry.range_m_at(rows + 0.5))
        bearing = np.radians(np.asarray(geometry.bearing_deg_at(cols + 0.5)))
        u_flat, v = layout.to_px(range_m * np.sin(bearing), range_m * np.cos(bearing))
        u = fan.image_u(u_flat)
        # remap indexes pixel centres: the centre of pixel u sits at edge coordinate u + 0.5.
        return cls(
            fan,
            width_px,
            height_px,
            geometry,
            layout,
            (u - 0.5).astype(np.float32),
            (v - 0.5).astype(np.float32),
        )

    def coverage(self) -> float:
        """Share of the polar grid's samples that fall inside the fan image."""
        inside = (
            (self.map_x >= -0.5)
            & (self.map_x <= self.width_px - 0.5)
            & (self.map_y >= -0.5)
            & (self.map_y <= self.height_px - 0.5)
        )
        return float(inside.mean())

    def fan_mask(self) -> np.ndarray:
        """The image pixels whose centre lies inside the polar grid's sector (beam and row edges)."""
        v, u = np.mgrid[0 : self.height_px, 0 : self.width_px].astype(np.float64) + 0.5
        x_m, y_m = self.layout.to_m(self.fan.unstretched_u(u), v)
        cols = np.asarray(self.geometry.x_at_bearing(np.degrees(np.arctan2(x_m, y_m))))
        rows = np.asarray(self.geometry.y_at_range(np.hypot(x_m, y_m)))
        return (cols >= 0) & (cols <= self.geometry.n_beams) & (rows >= 0) & (rows <= self.geometry.n_ranges)

    def fan_agreement(self, image: np.ndarray) -> float:
        """How well the image's drawn (non-zero) area matches the geometry's sector: their IOU."""
        drawn = image > 0
        fan = self._mask()
        union = np.count_nonzero(drawn | fan)
        return float(np.count_nonzero(drawn & fan) / union) if union else 0.0

    def _mask(self) -> np.ndarray:
        cached = self._cache.get("mask")
        if cached is None:
            cached = self._cache["mask"] = self.fan_mask()
        return cached

    def polar(self, image: np.ndarray, *, nearest: bool = False) -> np.ndarray:
        """The polar frame of a fan image (linear), or of a label mask (``nearest=True``)."""
        interpolation = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
        return cv2.remap(
            image, self.map_x, self.map_y, interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=0
        )

    def polar_box(self, box: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
        """The polar box (pixel edges) that covers a fan box, through the geometry module."""
        # fan_box_to_polar works in the geometry's own fan layout (same scale): shift the box there.
        standard = fan_layout(self.geometry, self.layout.px_per_m)
        du = (self.layout.x_left_m - standard.x_left_m) * self.layout.px_per_m
        dv = (standard.y_top_m - self.layout.y_top_m) * self.layout.px_per_m
        u0, v0, u1, v1 = box
        u0, u1 = float(self.fan.unstretched_u(u0)), float(self.fan.unstretched_u(u1))
        return fan_box_to_polar((u0 + du, v0 + dv, u1 + du, v1 + dv), self.geometry, self.layout.px_per_m)


# --- boxes ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FanBox:
    """One annotated object on a fan image; ``file`` and ``line`` locate it for messages."""

    label: str
    box: tuple[float, float, float, float]
    file: str
    line: int | None


class _XmlNode:
    __slots__ = ("children", "line", "tag", "text")

    def __init__(self, tag: str, line: int) -> None:
        self.tag = tag
        self.line = line
        self.text = ""
        self.children: list[_XmlNode] = []

    def find(self, tag: str) -> _XmlNode | None:
        return next((c for c in self.children if c.tag == tag), None)


def _parse_xml(data: bytes, name: str) -> _XmlNode:
    """A small element tree with line numbers; DOCTYPE and entity declarations are refused."""
    root = _XmlNode("", 0)
    stack = [root]
    parser = xml.parsers.expat.ParserCreate()

    def start(tag: str, _attrs: dict[str, str]) -> None:
        node = _XmlNode(tag, parser.CurrentLineNumber)
        stack[-1].children.append(node)
        stack.append(node)

    def end(_tag: str) -> None:
        stack.pop()

    def text(chars: str) -> None:
        stack[-1].text += chars

    def refuse(*_: Any) -> None:
        raise InputError(
            "DOCTYPE and entity declarations are not accepted", file=name, line=parser.CurrentLineNumber
        )

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    parser.CharacterDataHandler = text
    parser.StartDoctypeDeclHandler = refuse
    parser.EntityDeclHandler = refuse
    try:
        parser.Parse(data, True)
    except xml.parsers.expat.ExpatError as exc:
        raise InputError(
            f"malformed XML: {xml.parsers.expat.ErrorString(exc.code)}", file=name, line=exc.lineno
        ) from None
    if not root.children:
        raise InputError("holds no XML element", file=name)
    return root.children[0]


def read_voc_xml(path: Path, name: str) -> tuple[list[FanBox], tuple[int, int] | None]:
    """Boxes of a Pascal VOC annotation (``xmin ymin xmax ymax`` or ``x y w h`` in ``bndbox``).

    Returns the boxes and the ``size`` the file states (width, height), if any.
    """
    node = _parse_xml(path.read_bytes(), name)
    size: tuple[int, int] | None = None
    size_node = node.find("size")
    if size_node is not None:
        try:
            width_node, height_node = size_node.find("width"), size_node.find("height")
            if width_node is not None and height_node is not None:
                size = (int(width_node.text.strip()), int(height_node.text.strip()))
        except ValueError:
            raise InputError(
                "width and height must be integers", file=name, line=size_node.line, field="size"
            ) from None
    boxes: list[FanBox] = []
    for obj in (c for c in node.children if c.tag == "object"):
        label_node = obj.find("name")
        label = label_node.text.strip() if label_node is not None else ""
        if not label:
            raise InputError("object without a <name>", file=name, line=obj.line, field="object.name")
        bnd = obj.find("bndbox")
        if bnd is None:
            raise InputError("object without a <bndbox>", file=name, line=obj.line, field="object.bndbox")
        fields: dict[str, float] = {}
        for child in bnd.children:
            try:
                fields[child.tag] = float(child.text.strip())
            except ValueError:
                raise InputError(
                    f"<{child.tag}> must be a number, got {child.text.strip()!r}",
                    file=name,
                    line=child.line,
                    field=f"bndbox.{child.tag}",
                ) from None
        if {"xmin", "ymin", "xmax", "ymax"} <= fields.keys():
            xyxy = (fields["xmin"], fields["ymin"], fields["xmax"], fields["ymax"])
        elif {"x", "y", "w", "h"} <= fields.keys():
            xyxy = (fields["x"], fields["y"], fields["x"] + fields["w"], fields["y"] + fields["h"])
        else:
            raise InputError(
                "<bndbox> needs xmin, ymin, xmax, ymax (or x, y, w, h)",
                file=name,
                line=bnd.line,
                field="bndbox",
            )
        boxes.append(FanBox(label, xyxy, name, bnd.line))
    return boxes, size


def read_coco(path: Path, name: str) -> tuple[dict[str, list[FanBox]], dict[str, tuple[int, int]], list[str]]:
    """Boxes of a COCO JSON file by image file stem, the image sizes, and the category names by id."""
    data = read_json(path)
    if not isinstance(data, dict):
        raise InputError("expected a COCO JSON object with images, annotations, categories", file=name)
    for key in ("images", "annotations", "categories"):
        if not isinstance(data.get(key), list):
            raise InputError(f"missing the '{key}' list", file=name, field=key)
    categories: dict[int, str] = {}
    for index, cat in enumerate(data["categories"]):
        if (
            not isinstance(cat, dict)
            or not isinstance(cat.get("id"), int)
            or not isinstance(cat.get("name"), str)
        ):
            raise InputError(
                "each category needs an integer 'id' and a 'name'", file=name, field=f"categories[{index}]"
            )
        categories[cat["id"]] = cat["name"]
    images: dict[int, str] = {}
    sizes: dict[str, tuple[int, int]] = {}
    for index, image in enumerate(data["images"]):
        if (
            not isinstance(image, dict)
            or not isinstance(image.get("id"), int)
            or not isinstance(image.get("file_name"), str)
        ):
            raise InputError(
                "each image needs an integer 'id' and a 'file_name'", file=name, field=f"images[{index}]"
            )
        stem = Path(image["file_name"]).stem
        images[image["id"]] = stem
        if isinstance(image.get("width"), int) and isinstance(image.get("height"), int):
            sizes[stem] = (image["width"], image["height"])
    boxes: dict[str, list[FanBox]] = {}
    for index, ann in enumerate(data["annotations"]):
        where = f"annotations[{index}]"
        if not isinstance(ann, dict):
            raise InputError("expected an object", file=name, field=where)
        if ann.get("image_id") not in images:
            raise InputError(
                f"image_id {ann.get('image_id')!r} is not in 'images'", file=name, field=f"{where}.image_id"
            )
        if ann.get("category_id") not in categories:
            raise InputError(
                f"category_id {ann.get('category_id')!r} is not in 'categories'",
                file=name,
                field=f"{where}.category_id",
            )
        bbox = ann.get("bbox")
        if (
            not isinstance(bbox, list)
            or len(bbox) != 4
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in bbox)
        ):
            raise InputError("'bbox' must be [x, y, width, height]", file=name, field=f"{where}.bbox")
        x, y, w, h = (float(v) for v in bbox)
        stem = images[ann["image_id"]]
        boxes.setdefault(stem, []).append(
            FanBox(categories[ann["category_id"]], (x, y, x + w, y + h), name, None)
        )
    names = [categories[k] for k in sorted(categories)]
    return boxes, sizes, names


# --- the conversion ------------------------------------------------------------------------------


def parse_frame_selection(text: str) -> list[tuple[int, int]]:
    """``"0-1199"`` or ``"0-99,150,200-299"``: inclusive ranges of frame numbers."""
    ranges: list[tuple[int, int]] = []
    for part in text.split(","):
        part = part.strip()
        match = re.fullmatch(r"(\d+)(?:\s*-\s*(\d+))?", part)
        if not match:
            raise InputError(
                f"{part!r} is not a frame number or range; write e.g. 0-1199 or 0-99,150", field="frames"
            )
        lo = int(match.group(1))
        hi = int(match.group(2)) if match.group(2) is not None else lo
        if hi < lo:
            raise InputError(f"{part!r}: the range runs backwards", field="frames")
        ranges.append((lo, hi))
    return ranges


def frame_number(path: Path) -> int | None:
    """The frame number a file name carries: the last run of digits in its stem (``...-aris3k-17`` -> 17)."""
    found = re.findall(r"\d+", path.stem)
    return int(found[-1]) if found else None


def select_frames(images_dir: Path, frames: str | None) -> list[tuple[int, Path]]:
    """The fan images to convert, as (frame number, path) in frame order.

    Only names are looked at: a frame outside ``frames`` is never opened.
    """
    if not images_dir.is_dir():
        raise InputError("not a folder of fan images", file=str(images_dir))
    paths = sorted(p for p in images_dir.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    if not paths:
        raise InputError(f"holds no images ({', '.join(IMAGE_SUFFIXES)})", file=str(images_dir))
    ranges = parse_frame_selection(frames) if frames is not None else None
    numbered: list[tuple[int, Path]] = []
    for position, path in enumerate(paths):
        number = frame_number(path)
        if number is None:
            if ranges is not None:
                raise InputError(
                    "has no frame number in its name, so --frames cannot select it; "
                    "rename it or leave out --frames",
                    file=path.name,
                )
            number = position
        if ranges is None or any(lo <= number <= hi for lo, hi in ranges):
            numbered.append((number, path))
    if not numbered:
        raise InputError(
            f"no image is numbered within --frames {frames}", file=str(images_dir), field="frames"
        )
    numbers = [n for n, _ in numbered]
    if len(set(numbers)) != len(numbers):
        twice = sorted({n for n in numbers if numbers.count(n) > 1})[:3]
        raise InputError(
            f"several images carry frame number(s) {twice}", file=str(images_dir), field="frames"
        )
    return sorted(numbered)


def _read_grey(path: Path, name: str) -> np.ndarray:
    data = np.fromfile(str(path), dtype=np.uint8)
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if image is None:
        raise InputError("cannot decode the image", file=name)
    if image.dtype != np.uint8:
        raise InputError(f"pixels are {image.dtype}, not 8-bit; export 8-bit images", file=name)
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    return image


@dataclass
class FanDataset:
    """What to convert: the images, their boxes and masks, the classes and the geometry."""

    images_dir: Path
    fan: FanGeometry
    classes: list[str]  # mask value k (1-based) is classes[k - 1]; YOLO id i is classes[i]
    boxes: Path | None = None
    box_format: str | None = None  # voc, coco or yolo; None: from what `boxes` holds
    masks_dir: Path | None = None
    ignore: list[str] = field(default_factory=list)  # classes to leave out (a tank wall, say)
    frames: str | None = None
    fps: float = 1.0  # timestamps are frame number / fps
    name: str | None = None
    skip_other_fans: bool = False  # leave out frames whose fan does not match the geometry


def detect_box_format(boxes: Path) -> str:
    if boxes.is_file():
        if boxes.suffix.lower() == ".json":
            return "coco"
        raise InputError(
            "a box file must be COCO JSON; give a folder for VOC XML or YOLO text", file=str(boxes)
        )
    if not boxes.is_dir():
        raise InputError("not found", file=str(boxes), field="boxes")
    suffixes = {p.suffix.lower() for p in boxes.iterdir() if p.is_file()}
    if ".xml" in suffixes:
        return "voc"
    if ".txt" in suffixes:
        return "yolo"
    raise InputError("holds neither .xml (VOC) nor .txt (YOLO) box files", file=str(boxes), field="boxes")


def _check_box(item: FanBox, width: int, height: int) -> None:
    x0, y0, x1, y1 = item.box
    where = {"file": item.file, "line": item.line, "field": "bndbox" if item.line is not None else "bbox"}
    if not all(math.isfinite(v) for v in item.box):
        raise InputError(f"box {item.box} has non-finite coordinates", **where)  # type: ignore[arg-type]
    if x1 <= x0 or y1 <= y0:
        raise InputError(f"box {item.box} is empty or reversed; need x0 < x1 and y0 < y1", **where)  # type: ignore[arg-type]
    if x0 < 0 or y0 < 0 or x1 > width or y1 > height:
        raise InputError(
            f"{item.label} box ({x0:g}, {y0:g}, {x1:g}, {y1:g}) reaches outside the {width}x{height} image; "
            "fix the box (fan pixels, x right, y down)",
            **where,  # type: ignore[arg-type]
        )


def _truth_box(
    item: FanBox,
    value: int | None,
    mask: np.ndarray | None,
    polar_mask: np.ndarray | None,
    sampler: FanSampler,
) -> tuple[tuple[float, float, float, float] | None, str]:
    """The polar truth box of one object and how it was found (mask, mask_pixels, box or outside)."""
    cover = sampler.polar_box(item.box)
    if cover[2] - cover[0] <= 0 or cover[3] - cover[1] <= 0:
        return None, "outside"
    if mask is None or polar_mask is None or value is None:
        return cover, "box"
    c0, r0 = int(math.floor(cover[0])), int(math.floor(cover[1]))
    c1, r1 = int(math.ceil(cover[2])), int(math.ceil(cover[3]))
    rows, cols = np.nonzero(polar_mask[r0:r1, c0:c1] == value)
    if rows.size:
        return (
            float(c0 + cols.min()),
            float(r0 + rows.min()),
            float(c0 + cols.max() + 1),
            float(r0 + rows.max() + 1),
        ), "mask"
    # Too thin for the polar grid's samples: cover the object's fan pixels instead.
    x0, y0, x1, y1 = (
        int(math.floor(item.box[0])),
        int(math.floor(item.box[1])),
        int(math.ceil(item.box[2])),
        int(math.ceil(item.box[3])),
    )
    fv, fu = np.nonzero(mask[y0:y1, x0:x1] == value)
    if fv.size:
        box = sampler.polar_box(
            (float(x0 + fu.min()), float(y0 + fv.min()), float(x0 + fu.max() + 1), float(y0 + fv.max() + 1))
        )
        if box[2] > box[0] and box[3] > box[1]:
            return box, "mask_pixels"
    return cover, "box"


def _write_json(path: Path, data: Any) -> None:
    path.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")


def is_fan_bundle(folder: Path) -> bool:
    """Whether ``folder`` is a bundle this converter wrote (sensor.json says so)."""
    try:
        sensor = json.loads((folder / "sensor.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return (
        isinstance(sensor, dict)
        and isinstance(sensor.get("sonar"), dict)
        and sensor["sonar"].get("format") == FAN_FORMAT
    )


def convert_fan_images(
    dataset: FanDataset,
    out: Path,
    *,
    force: bool = False,
    progress: Progress | None = None,
    png_compression: int = 1,
) -> dict[str, Any]:
    """Write the sonar-only bundle of a fan-image data set into ``out``; returns its sensor metadata.

    Everything is written into a hidden folder beside ``out`` and moved into place at the end: a
    failure leaves nothing. ``out`` must not exist, be empty, or (with ``force``) be a bundle an
    earlier fan-image conversion wrote, which is then replaced.
    """
    out = Path(out)
    _check_target(out, force)
    classes, kept = _checked_classes(dataset)
    frames = select_frames(dataset.images_dir, dataset.frames)
    if not (math.isfinite(dataset.fps) and dataset.fps > 0):
        raise InputError(f"must be a positive number, got {dataset.fps}", field="fps")
    boxes = _BoxSource.open(dataset, classes)
    if dataset.masks_dir is not None and not dataset.masks_dir.is_dir():
        raise InputError("not a folder of masks", file=str(dataset.masks_dir), field="masks")

    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.converting-", dir=out.parent))
    run = _Conversion(dataset, classes, kept, boxes, staging, png_compression)
    try:
        (staging / "sonar").mkdir()
        (staging / "truth" / "sonar").mkdir(parents=True)
        for done, (number, path) in enumerate(frames, start=1):
            run.frame(number, path)
            if progress is not None:
                progress("fan images", done, len(frames))
        sensor = run.finish()
        _move_into_place(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return sensor


def _check_target(out: Path, force: bool) -> None:
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        if not force:
            raise InputError(
                "already exists; give a new --out folder (or --force to replace an earlier conversion)",
                file=str(out),
            )
        if not is_fan_bundle(out):
            raise InputError(
                "is not a bundle written by a fan-image conversion; --force replaces only those",
                file=str(out),
            )


def _checked_classes(dataset: FanDataset) -> tuple[list[str], list[str]]:
    """The classes in mask-value order, and those kept (not ``--ignore-class``)."""
    classes = list(dataset.classes)
    if not classes or len(set(classes)) != len(classes) or not all(c.strip() for c in classes):
        raise InputError(
            "give the class names, distinct and in mask-value order (value 1 first)", field="classes"
        )
    unknown_ignored = [c for c in dataset.ignore if c not in classes]
    if unknown_ignored:
        raise InputError(
            f"{', '.join(unknown_ignored)} is not a class ({', '.join(classes)})", field="ignore_class"
        )
    kept = [c for c in classes if c not in dataset.ignore]
    if not kept:
        raise InputError("every class is left out", field="ignore_class")
    return classes, kept


class _BoxSource:
    """The data set's fan boxes, per image: VOC XML or YOLO files beside each image, or one COCO file."""

    def __init__(self, folder: Path | None, box_format: str | None, classes: list[str]) -> None:
        self.folder, self.format, self.classes = folder, box_format, classes
        self.coco: dict[str, list[FanBox]] = {}
        self.coco_sizes: dict[str, tuple[int, int]] = {}

    @classmethod
    def open(cls, dataset: FanDataset, classes: list[str]) -> _BoxSource:
        if dataset.boxes is None:
            return cls(None, dataset.box_format, classes)
        box_format = dataset.box_format or detect_box_format(dataset.boxes)
        if box_format not in BOX_FORMATS:
            raise InputError(
                f"unknown box format {box_format!r}; use {', '.join(BOX_FORMATS)}", field="box_format"
            )
        source = cls(dataset.boxes, box_format, classes)
        if box_format == "coco":
            source.coco, source.coco_sizes, names = read_coco(dataset.boxes, dataset.boxes.name)
            strangers = [n for n in names if n not in classes]
            if strangers:
                raise InputError(
                    f"category {strangers[0]!r} is not in the class list ({', '.join(classes)}); "
                    "add it to --classes",
                    file=dataset.boxes.name,
                    field="categories",
                )
        return source

    def of(self, image: Path, width: int, height: int) -> list[FanBox]:
        """The fan boxes of one image (none when it has no box file)."""
        folder, stem = self.folder, image.stem
        if folder is None:
            return []
        if self.format == "voc":
            xml_path = folder / f"{stem}.xml"
            if not xml_path.is_file():
                return []
            items, size = read_voc_xml(xml_path, f"{folder.name}/{xml_path.name}")
            if size is not None and size != (width, height):
                raise InputError(
                    f"states a {size[0]}x{size[1]} image, but {image.name} is {width}x{height}",
                    file=f"{folder.name}/{xml_path.name}",
                    field="size",
                )
            return items
        if self.format == "yolo":
            txt = folder / f"{stem}.txt"
            if not txt.is_file():
                return []
            name = f"{folder.name}/{txt.name}"
            text = txt.read_text(encoding="utf-8")
            parsed = parse_yolo(text, width, height, self.classes, file=name)
            numbers = [
                i
                for i, raw in enumerate(text.splitlines(), start=1)
                if raw.strip() and not raw.strip().startswith("#")
            ]
            return [FanBox(b.label, b.xyxy, name, n) for b, n in zip(parsed, numbers, strict=True)]
        if stem in self.coco_sizes and self.coco_sizes[stem] != (width, height):
            raise InputError(
                f"states a {self.coco_sizes[stem][0]}x{self.coco_sizes[stem][1]} image for {image.name}, "
                f"which is {width}x{height}",
                file=folder.name,
                field="images",
            )
        return self.coco.get(stem, [])


class _Conversion:
    """One conversion's state: the fan sampler (from the first image), what was written, the counts."""

    def __init__(
        self,
        dataset: FanDataset,
        classes: list[str],
        kept: list[str],
        boxes: _BoxSource,
        staging: Path,
        png_compression: int,
    ) -> None:
        self.dataset, self.classes, self.kept = dataset, classes, kept
        self.boxes, self.staging = boxes, staging
        self.values = {name: index + 1 for index, name in enumerate(classes)}
        self.params = [cv2.IMWRITE_PNG_COMPRESSION, png_compression]
        self.sampler: FanSampler | None = None
        self.rows: list[tuple[str, float]] = []
        self.counts = dict.fromkeys(("mask", "mask_pixels", "box", "outside", "ignored"), 0)
        self.frames_without_mask = 0
        self.other_fans: list[int] = []
        self.converted: list[int] = []

    def _sampler_for(self, image: np.ndarray, image_name: str) -> FanSampler:
        height, width = image.shape
        if self.sampler is None:
            self.sampler = FanSampler.build(self.dataset.fan, width, height)
            if self.sampler.coverage() < 0.98:
                raise InputError(
                    f"{100 * (1 - self.sampler.coverage()):.0f}% of the polar grid falls outside the "
                    f"{width}x{height} image; check the apex, bearings and near/far radius",
                    file=image_name,
                    field="geometry",
                )
        elif (width, height) != (self.sampler.width_px, self.sampler.height_px):
            raise InputError(
                f"image is {width}x{height}, the first image is "
                f"{self.sampler.width_px}x{self.sampler.height_px}; all fan images must have one size",
                file=image_name,
            )
        return self.sampler

    def frame(self, number: int, path: Path) -> None:
        """Convert one fan image: its polar frame and its truth boxes."""
        dataset = self.dataset
        image_name = f"{dataset.images_dir.name}/{path.name}"
        image = _read_grey(path, image_name)
        height, width = image.shape
        sampler = self._sampler_for(image, image_name)
        if sampler.fan_agreement(image) < FAN_MATCH_IOU:
            self.other_fans.append(number)
            if dataset.skip_other_fans:
                return
        stem = path.stem
        if not cv2.imwrite(str(self.staging / "sonar" / f"{stem}.png"), sampler.polar(image), self.params):
            raise InputError("could not write the polar frame", file=f"sonar/{stem}.png")
        self.rows.append((f"{stem}.png", number / dataset.fps))
        self.converted.append(number)
        items = self.boxes.of(path, width, height)
        mask, polar_mask = self._mask(stem, path, image, sampler)
        truth: list[Box] = []
        for item in items:
            if item.label not in self.values:
                raise InputError(
                    f"unknown class {item.label!r}; the classes are {', '.join(self.classes)} "
                    "(add it to --classes, or leave it out with --ignore-class)",
                    file=item.file,
                    line=item.line,
                    field="name",
                )
            _check_box(item, width, height)
            if item.label in dataset.ignore:
                self.counts["ignored"] += 1
                continue
            found, how = _truth_box(item, self.values[item.label], mask, polar_mask, sampler)
            self.counts[how] += 1
            if found is not None:
                truth.append(Box(*found, item.label))
        geometry = sampler.geometry
        lines = [to_yolo_line(b, geometry.n_beams, geometry.n_ranges, self.kept) for b in truth]
        (self.staging / "truth" / "sonar" / f"{stem}.txt").write_text(
            "".join(line + "\n" for line in lines), encoding="utf-8"
        )

    def _mask(
        self, stem: str, path: Path, image: np.ndarray, sampler: FanSampler
    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The image's class mask (fan and polar), or none when it has no mask file."""
        masks_dir = self.dataset.masks_dir
        if masks_dir is None:
            return None, None
        mask_path = next(
            (
                masks_dir / f"{stem}{suffix}"
                for suffix in (".png", ".bmp", ".tif", ".tiff")
                if (masks_dir / f"{stem}{suffix}").is_file()
            ),
            None,
        )
        if mask_path is None:
            self.frames_without_mask += 1
            return None, None
        mask_name = f"{masks_dir.name}/{mask_path.name}"
        mask = _read_grey(mask_path, mask_name)
        if mask.shape != image.shape:
            raise InputError(
                f"mask is {mask.shape[1]}x{mask.shape[0]}, its image {path.name} is "
                f"{image.shape[1]}x{image.shape[0]}; masks must match their images pixel for pixel",
                file=mask_name,
            )
        top = int(mask.max())
        if top > len(self.classes):
            raise InputError(
                f"holds mask value {top}, but only {len(self.classes)} classes are given "
                f"(value k is the k-th of --classes); add the missing class names",
                file=mask_name,
            )
        return mask, sampler.polar(mask, nearest=True)

    def finish(self) -> dict[str, Any]:
        """Write frames.csv, survey.json, sonar.json and sensor.json; returns the sensor metadata."""
        dataset, sampler, staging = self.dataset, self.sampler, self.staging
        assert sampler is not None
        if not self.rows:
            raise InputError(
                f"no selected image is drawn with this geometry's fan (IOU >= {FAN_MATCH_IOU}); "
                "check the geometry",
                file=str(dataset.images_dir),
                field="geometry",
            )
        with (staging / "sonar" / "frames.csv").open("w", encoding="utf-8") as fh:
            fh.write("file,timestamp\n")
            for name, stamp in self.rows:
                fh.write(f"{name},{stamp!r}\n")
        geometry = sampler.geometry
        _write_json(
            staging / "survey.json",
            {"name": dataset.name or dataset.images_dir.resolve().parent.name, "classes": self.kept},
        )
        _write_json(
            staging / "sonar.json",
            {
                "range_min_m": geometry.range_min_m,
                "range_max_m": geometry.range_max_m,
                "n_ranges": geometry.n_ranges,
                "bearings_deg": [round(float(b), 9) for b in geometry.bearings_deg],
            },
        )
        counts = self.counts
        sensor = {
            "format": FAN_FORMAT,
            "source": str(dataset.images_dir),
            "n_frames": len(self.rows),
            "frames": dataset.frames,
            "first_frame": self.converted[0],
            "last_frame": self.converted[-1],
            "other_fan_frames": self.other_fans,
            "other_fans_skipped": dataset.skip_other_fans,
            "image_size_px": [sampler.width_px, sampler.height_px],
            "fan_geometry": dataset.fan.as_json(),
            "n_beams": geometry.n_beams,
            "n_ranges": geometry.n_ranges,
            "range_min_m": geometry.range_min_m,
            "range_max_m": geometry.range_max_m,
            "boxes": {"format": self.boxes.format, "source": str(dataset.boxes) if dataset.boxes else None},
            "masks": str(dataset.masks_dir) if dataset.masks_dir else None,
            "ignored_classes": list(dataset.ignore),
            "truth_boxes": {
                "from_mask": counts["mask"],
                "from_mask_pixels": counts["mask_pixels"],
                "from_box": counts["box"],
                "outside_fan": counts["outside"],
                "ignored": counts["ignored"],
            },
            "warnings": self._warnings(),
        }
        _write_json(staging / "sensor.json", {"sonar": sensor})
        return sensor

    def _warnings(self) -> list[str]:
        warnings = []
        if self.counts["outside"]:
            warnings.append(
                f"{self.counts['outside']} box(es) lie outside the fan's range window and were left out"
            )
        if self.other_fans and not self.dataset.skip_other_fans:
            warnings.append(
                f"{len(self.other_fans)} frame(s) are drawn with another fan than the geometry's (IOU < "
                f"{FAN_MATCH_IOU}; first: {self.other_fans[0]}): another set-up? --skip-other-fans leaves "
                "them out"
            )
        if self.frames_without_mask:
            warnings.append(
                f"{self.frames_without_mask} frame(s) have no mask; their truth covers the fan boxes"
            )
        return warnings


def _move_into_place(staging: Path, out: Path) -> None:
    """The finished bundle to ``out``; an earlier conversion there (checked) is replaced."""
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        os.replace(out, old / out.name)
        os.replace(staging, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(staging, out)


def class_list(text: str | Sequence[str] | None) -> list[str]:
    """Class names from ``"Bottle,Can"`` (or a list), in order."""
    if text is None:
        return []
    items: Iterable[str] = text.split(",") if isinstance(text, str) else text
    return [c.strip() for c in items if c.strip()]
