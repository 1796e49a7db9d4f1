"""Forward-looking-sonar geometry: bearing tables, range axis, polar <-> fan images and boxes.

Conventions (fixed; bundles written by other programs follow them):
- A polar image is 8-bit greyscale, row = range bin, row 0 = ``range_min_m``, the last row =
  ``range_max_m``; column = beam in the order of ``bearings_deg``, which ascend (negative = port,
  left as seen in the optical image).
- Boxes use pixel-edge coordinates: a box ``x0, y0, x1, y1`` covers columns [x0, x1) and rows
  [y0, y1). Pixel ``(row, col)`` has its centre at ``(row + 0.5, col + 0.5)`` in edge coordinates.
- The fan (cartesian) image has the sonar at the bottom centre, forward up, starboard right, at
  ``px_per_m`` pixels per metre; fan pixel ``(v, u)`` centre lies at
  ``x_m = x_left_m + (u + 0.5) / px_per_m``, ``y_m = y_top_m - (v + 0.5) / px_per_m``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

from app.core.errors import JSON_TOO_DEEP, InputError, Problem

Spacing = Literal["sine", "uniform"]


def bearing_table_deg(fov_deg: float, n_beams: int, spacing: Spacing = "sine") -> np.ndarray:
    """Ascending beam bearings in degrees for a symmetric sector.

    ``sine`` spaces beams equally in sin(bearing) (the Tritech Gemini "inverse sinusoid"
    default: denser at the centre); ``uniform`` spaces them equally in angle.
    """
    if n_beams < 2:
        raise InputError("needs at least 2 beams", field="n_beams")
    if not 0 < fov_deg < 180:
        raise InputError(f"fov_deg must be in (0, 180), got {fov_deg}", field="fov_deg")
    half_rad = math.radians(fov_deg / 2)
    if spacing == "sine":
        sines = np.linspace(-math.sin(half_rad), math.sin(half_rad), n_beams)
        return np.degrees(np.arcsin(sines))
    if spacing == "uniform":
        return np.linspace(-fov_deg / 2, fov_deg / 2, n_beams)
    raise InputError(f"unknown spacing {spacing!r}; use 'sine' or 'uniform'", field="spacing")


@dataclass(frozen=True, eq=False)
class SonarGeometry:
    """The polar grid of one sonar frame: range axis and per-beam bearings."""

    range_min_m: float
    range_max_m: float
    n_ranges: int
    bearings_deg: np.ndarray
    yaw_offset_deg: float = 0.0
    _key: tuple[Any, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        bearings = np.asarray(self.bearings_deg, dtype=np.float64)
        object.__setattr__(self, "bearings_deg", bearings)
        if bearings.ndim != 1 or bearings.size < 2:
            raise InputError("bearings_deg needs at least 2 values", field="bearings_deg")
        if not np.all(np.isfinite(bearings)) or not np.all(np.diff(bearings) > 0):
            raise InputError("bearings_deg must be finite and strictly ascending", field="bearings_deg")
        if not (math.isfinite(self.range_min_m) and math.isfinite(self.range_max_m)):
            raise InputError("range_min_m and range_max_m must be finite numbers", field="range_max_m")
        if not 0 <= self.range_min_m < self.range_max_m:
            raise InputError(
                f"need 0 <= range_min_m < range_max_m, got {self.range_min_m} and {self.range_max_m}",
                field="range_max_m",
            )
        if self.n_ranges < 2:
            raise InputError("a sonar frame needs at least 2 range rows", field="n_ranges")
        key = (self.range_min_m, self.range_max_m, self.n_ranges, bearings.tobytes(), self.yaw_offset_deg)
        object.__setattr__(self, "_key", key)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, SonarGeometry) and self._key == other._key

    def __hash__(self) -> int:
        return hash(self._key)

    @property
    def n_beams(self) -> int:
        return int(self.bearings_deg.size)

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols) of the polar image."""
        return (self.n_ranges, self.n_beams)

    @property
    def range_step_m(self) -> float:
        """Distance between the centres of neighbouring range rows."""
        return (self.range_max_m - self.range_min_m) / (self.n_ranges - 1)

    def ranges_m(self) -> np.ndarray:
        """Range of each row centre."""
        return np.linspace(self.range_min_m, self.range_max_m, self.n_ranges)

    def range_m_at(self, y_edge: np.ndarray | float) -> np.ndarray | float:
        """Range at pixel-edge row coordinate ``y`` (row centre r sits at y = r + 0.5)."""
        return self.range_min_m + (np.asarray(y_edge, dtype=np.float64) - 0.5) * self.range_step_m

    def y_at_range(self, range_m: np.ndarray | float) -> np.ndarray | float:
        """Pixel-edge row coordinate of a range (inverse of :meth:`range_m_at`)."""
        return (np.asarray(range_m, dtype=np.float64) - self.range_min_m) / self.range_step_m + 0.5

    def bearing_deg_at(self, x_edge: np.ndarray | float) -> np.ndarray | float:
        """Bearing at pixel-edge column coordinate ``x``, linear between beam centres.

        Beyond the outermost beams the end spacing is extrapolated by up to half a beam.
        """
        col = np.asarray(x_edge, dtype=np.float64) - 0.5
        idx = np.arange(self.n_beams, dtype=np.float64)
        inside = np.interp(col, idx, self.bearings_deg)
        lo_step = self.bearings_deg[1] - self.bearings_deg[0]
        hi_step = self.bearings_deg[-1] - self.bearings_deg[-2]
        result = np.where(col < 0, self.bearings_deg[0] + col * lo_step, inside)
        result = np.where(
            col > self.n_beams - 1, self.bearings_deg[-1] + (col - self.n_beams + 1) * hi_step, result
        )
        return result

    def x_at_bearing(self, bearing_deg: np.ndarray | float) -> np.ndarray | float:
        """Pixel-edge column coordinate of a bearing (inverse of :meth:`bearing_deg_at`)."""
        bearing = np.asarray(bearing_deg, dtype=np.float64)
        idx = np.arange(self.n_beams, dtype=np.float64)
        inside = np.interp(bearing, self.bearings_deg, idx)
        lo_step = self.bearings_deg[1] - self.bearings_deg[0]
        hi_step = self.bearings_deg[-1] - self.bearings_deg[-2]
        col = np.where(bearing < self.bearings_deg[0], (bearing - self.bearings_deg[0]) / lo_step, inside)
        col = np.where(
            bearing > self.bearings_deg[-1],
            self.n_beams - 1 + (bearing - self.bearings_deg[-1]) / hi_step,
            col,
        )
        return col + 0.5

    def beam_width_deg(self) -> np.ndarray:
        """Angular width of each beam (distance between neighbouring beam centres)."""
        return np.gradient(self.bearings_deg)

    def with_rows(self, n_ranges: int) -> SonarGeometry:
        return SonarGeometry(
            self.range_min_m, self.range_max_m, n_ranges, self.bearings_deg, self.yaw_offset_deg
        )


@dataclass(frozen=True)
class SonarSpec:
    """The contents of ``sonar.json``: the grid without the row count, which the images give."""

    range_min_m: float
    range_max_m: float
    bearings_deg: tuple[float, ...]
    yaw_offset_deg: float = 0.0
    n_ranges: int | None = None

    def geometry(self, n_ranges: int | None = None) -> SonarGeometry:
        rows = n_ranges if n_ranges is not None else self.n_ranges
        if rows is None:
            raise InputError(
                "the number of range rows is unknown; give an image or 'n_ranges'", field="n_ranges"
            )
        return SonarGeometry(
            self.range_min_m, self.range_max_m, rows, np.asarray(self.bearings_deg), self.yaw_offset_deg
        )

    @property
    def n_beams(self) -> int:
        return len(self.bearings_deg)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "range_min_m": self.range_min_m,
            "range_max_m": self.range_max_m,
            "bearings_deg": [round(float(b), 9) for b in self.bearings_deg],
        }
        if self.yaw_offset_deg:
            out["yaw_offset_deg"] = self.yaw_offset_deg
        if self.n_ranges is not None:
            out["n_ranges"] = self.n_ranges
        return out

    @classmethod
    def from_json(cls, data: Any, *, file: str = "sonar.json") -> SonarSpec:
        """Parse and validate a ``sonar.json`` document, naming the field that is wrong."""
        if not isinstance(data, dict):
            raise InputError("expected a JSON object", file=file)

        def number(name: str, default: float | None = None) -> float:
            value = data.get(name, default)
            if value is None:
                raise InputError(f"missing required field '{name}'", file=file, field=name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise InputError(f"'{name}' must be a finite number, got {value!r}", file=file, field=name)
            return float(value)

        range_min = number("range_min_m", 0.0)
        range_max = number("range_max_m")
        yaw = number("yaw_offset_deg", 0.0)
        if "bearings_deg" in data:
            raw = data["bearings_deg"]
            if not isinstance(raw, list) or len(raw) < 2:
                raise InputError(
                    "'bearings_deg' must be a list of at least 2 numbers", file=file, field="bearings_deg"
                )
            try:
                bearings = np.asarray(raw, dtype=np.float64)
            except (TypeError, ValueError):
                raise InputError(
                    "'bearings_deg' must hold numbers only", file=file, field="bearings_deg"
                ) from None
            if not np.all(np.isfinite(bearings)) or not np.all(np.diff(bearings) > 0):
                raise InputError(
                    "'bearings_deg' must be finite and strictly ascending (port to starboard)",
                    file=file,
                    field="bearings_deg",
                )
        elif "fov_deg" in data or "n_beams" in data:
            fov = number("fov_deg")
            n_beams = data.get("n_beams")
            if isinstance(n_beams, bool) or not isinstance(n_beams, int) or n_beams < 2:
                raise InputError(
                    f"'n_beams' must be an integer >= 2, got {n_beams!r}", file=file, field="n_beams"
                )
            spacing = data.get("spacing", "sine")
            if spacing not in ("sine", "uniform"):
                raise InputError(
                    f"'spacing' must be 'sine' or 'uniform', got {spacing!r}", file=file, field="spacing"
                )
            try:
                bearings = bearing_table_deg(fov, n_beams, spacing)
            except InputError as exc:
                raise InputError(
                    [Problem(p.message, file=file, field=p.field) for p in exc.problems]
                ) from None
        else:
            raise InputError(
                "give either 'bearings_deg' or 'fov_deg' with 'n_beams'", file=file, field="bearings_deg"
            )
        if not 0 <= range_min < range_max:
            raise InputError(
                f"need 0 <= range_min_m < range_max_m, got {range_min} and {range_max}",
                file=file,
                field="range_max_m",
            )
        n_ranges = data.get("n_ranges")
        if n_ranges is not None and (
            isinstance(n_ranges, bool) or not isinstance(n_ranges, int) or n_ranges < 2
        ):
            raise InputError(
                f"'n_ranges' must be an integer >= 2, got {n_ranges!r}", file=file, field="n_ranges"
            )
        return cls(range_min, range_max, tuple(float(b) for b in bearings), yaw, n_ranges)

    @classmethod
    def load(cls, path: str | Path) -> SonarSpec:
        path = Path(path)
        return cls.from_json(read_json(path), file=path.name)


def read_json(path: Path) -> Any:
    """Read a JSON file; a malformed one raises an InputError naming file and line."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError("file not found", file=str(path.name)) from None
    except UnicodeDecodeError:
        raise InputError("not UTF-8 text", file=str(path.name)) from None
    return parse_json(text, file=path.name)


def parse_json(text: str, *, file: str) -> Any:
    """Parse JSON text; a malformed one raises an InputError naming `file` and the line."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        message = f"malformed JSON: {exc.msg} (column {exc.colno})"
        raise InputError(message, file=file, line=exc.lineno) from None
    except RecursionError:
        raise InputError(JSON_TOO_DEEP, file=file) from None

@dataclass(frozen=True)
class FanLayout:
    """Size and placement of the fan image for a geometry at a given resolution."""

    px_per_m: float
    width_px: int
    height_px: int
    x_left_m: float
    y_top_m: float

    def to_px(self, x_m: np.ndarray, y_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Metres (x right, y forward) to fan pixel-edge coordinates (u, v)."""
        return (np.asarray(x_m) - self.x_left_m) * self.px_per_m, (
            self.y_top_m - np.asarray(y_m)
        ) * self.px_per_m

    def to_m(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fan pixel-edge coordinates (u, v) to metres (x right, y forward)."""
        return self.x_left_m + np.asarray(u) / self.px_per_m, self.y_top_m - np.asarray(v) / self.px_per_m


def fan_layout(geometry: SonarGeometry, px_per_m: float | None = None) -> FanLayout:
    """Fan image layout; by default one fan pixel per range bin along the boresight."""
    scale = (
        px_per_m
        if px_per_m is not None
        else (geometry.n_ranges - 1) / (geometry.range_max_m - geometry.range_min_m)
    )
    theta = np.radians(geometry.bearings_deg)
    r_max = geometry.range_max_m
    r_min = geometry.range_min_m
    # Half a beam beyond the outer beams so the outer columns are drawn whole.
    lo = math.radians(float(geometry.bearing_deg_at(0.0)))
    hi = math.radians(float(geometry.bearing_deg_at(geometry.n_beams)))
    x_left = min(0.0, r_max * math.sin(lo), r_min * math.sin(lo))
    x_right = max(0.0, r_max * math.sin(hi), r_min * math.sin(hi))
    y_top = r_max if lo <= 0 <= hi else r_max * max(math.cos(lo), math.cos(hi))
    y_bottom = min(0.0, float(np.min(r_max * np.cos(theta))))
    width = int(math.ceil((x_right - x_left) * scale)) + 1
    height = int(math.ceil((y_top - y_bottom) * scale)) + 1
    return FanLayout(scale, width, height, x_left, y_top)


@lru_cache(maxsize=16)
def _fan_maps(geometry: SonarGeometry, px_per_m: float | None) -> tuple[FanLayout, np.ndarray, np.ndarray]:
    layout = fan_layout(geometry, px_per_m)
    v, u = np.mgrid[0 : layout.height_px, 0 : layout.width_px].astype(np.float64)
    x_m, y_m = layout.to_m(u + 0.5, v + 0.5)
    range_m = np.hypot(x_m, y_m)
    bearing_deg = np.degrees(np.arctan2(x_m, y_m))
    map_col = np.asarray(geometry.x_at_bearing(bearing_deg)) - 0.5
    map_row = np.asarray(geometry.y_at_range(range_m)) - 0.5
    outside = (
        (map_col < -0.5)
        | (map_col > geometry.n_beams - 0.5)
        | (map_row < -0.5)
        | (map_row > geometry.n_ranges - 0.5)
    )
    map_col[outside] = -10
    map_row[outside] = -10
    return layout, map_col.astype(np.float32), map_row.astype(np.float32)


def polar_to_fan(
    image: np.ndarray, geometry: SonarGeometry, px_per_m: float | None = None, *, nearest: bool = False
) -> np.ndarray:
    """Resample a polar image into the fan view (cached ``cv2.remap`` maps).

    Use ``nearest=True`` for masks and label images, which must not be blended.
    """
    if image.shape[:2] != geometry.shape:
        raise InputError(
            f"image is {image.shape[1]}x{image.shape[0]} (beams x ranges), geometry expects "
            f"{geometry.n_beams}x{geometry.n_ranges}"
        )
    _, map_col, map_row = _fan_maps(geometry, px_per_m)
    interpolation = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    return cv2.remap(image, map_col, map_row, interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def fan_mask(geometry: SonarGeometry, px_per_m: float | None = None) -> np.ndarray:
    """Boolean mask of the fan pixels that the sonar covers."""
    _, map_col, _ = _fan_maps(geometry, px_per_m)
    return map_col > -1


def _edge_samples(x0: float, y0: float, x1: float, y1: float, n: int = 33) -> tuple[np.ndarray, np.ndarray]:
    t = np.linspace(0.0, 1.0, n)
    xs = np.concatenate([x0 + (x1 - x0) * t, np.full(n, x1), x1 + (x0 - x1) * t, np.full(n, x0)])
    ys = np.concatenate([np.full(n, y0), y0 + (y1 - y0) * t, np.full(n, y1), y1 + (y0 - y1) * t])
    return xs, ys


def polar_box_to_fan(
    box: tuple[float, float, float, float], geometry: SonarGeometry, px_per_m: float | None = None
) -> tuple[float, float, float, float]:
    """Axis-aligned fan box (pixel edges) that encloses a polar box's annular sector."""
    layout = fan_layout(geometry, px_per_m)
    x0, y0, x1, y1 = box
    cols, rows = _edge_samples(x0, y0, x1, y1)
    bearing = np.radians(np.asarray(geometry.bearing_deg_at(cols)))
    range_m = np.maximum(np.asarray(geometry.range_m_at(rows)), 0.0)
    xs_m, ys_m = range_m * np.sin(bearing), range_m * np.cos(bearing)
    # The sector's far arc bulges beyond its corners where it crosses the boresight.
    b_lo, b_hi = float(geometry.bearing_deg_at(x0)), float(geometry.bearing_deg_at(x1))
    if b_lo <= 0 <= b_hi:
        xs_m = np.append(xs_m, 0.0)
        ys_m = np.append(ys_m, float(geometry.range_m_at(y1)))
    u, v = layout.to_px(xs_m, ys_m)
    return float(u.min()), float(v.min()), float(u.max()), float(v.max())


def fan_box_to_polar(
    box: tuple[float, float, float, float], geometry: SonarGeometry, px_per_m: float | None = None
) -> tuple[float, float, float, float]:
    """Polar box (pixel edges) that covers a fan rectangle, clipped to the image."""
    layout = fan_layout(geometry, px_per_m)
    u0, v0, u1, v1 = box
    us, vs = _edge_samples(u0, v0, u1, v1)
    x_m, y_m = layout.to_m(us, vs)
    range_m = np.hypot(x_m, y_m)
    bearing_deg = np.degrees(np.arctan2(x_m, y_m))
    origin_u, origin_v = layout.to_px(np.array(0.0), np.array(0.0))
    r_lo = (
        0.0
        if (min(u0, u1) <= origin_u <= max(u0, u1) and min(v0, v1) <= origin_v <= max(v0, v1))
        else float(range_m.min())
    )
    cols = np.asarray(geometry.x_at_bearing(bearing_deg))
    y_lo = float(geometry.y_at_range(r_lo))
    y_hi = float(geometry.y_at_range(float(range_m.max())))
    x_lo, x_hi = float(cols.min()), float(cols.max())
    return clip_box((x_lo, y_lo, x_hi, y_hi), geometry.n_beams, geometry.n_ranges)


def clip_box(
    box: tuple[float, float, float, float], width: int, height: int
) -> tuple[float, float, float, float]:
    x0, y0, x1, y1 = box
    return (
        min(max(x0, 0.0), width),
        min(max(y0, 0.0), height),
        min(max(x1, 0.0), width),
        min(max(y1, 0.0), height),
    )


def polar_point_to_xy_m(row: float, col: float, geometry: SonarGeometry) -> tuple[float, float]:
    """Metres (x starboard, y forward) of a polar pixel-edge point."""
    r = float(geometry.range_m_at(row))
    b = math.radians(float(geometry.bearing_deg_at(col)))
    return r * math.sin(b), r * math.cos(b)
