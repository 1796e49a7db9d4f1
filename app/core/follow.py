"""Follow a corrected sonar box through the next pings: the same object, a little further on.

A reviewer's box in one ping marks an object that the following pings show too, a few centimetres
away. Each next frame is searched near where the object was (its last range and bearing plus its
last motion), within a window set by a top speed in metres and degrees per ping, by normalised
cross-correlation of the box's patch with its margin, both smoothed over about a resolution cell
so that speckle, which is new in every ping, does not take part. The patch is taken again from
each frame where it was found (blended with the reviewer's, ``keep_first``), so the track follows
the object as its echo changes; the match is then pulled ``recentre`` of the way to where the
echo's centroid puts the box (as the reviewer placed it about the echo), which stops the small
errors of the correlation adding up over the pings. The box keeps the corrected box's size
(scaling it with the echo's measured extent shortened the runs of right proposals). A match under
``min_score`` ends the track, and says so.

On simulated surveys (512 x 1500 frames) 81 % of the proposals one ping on are at IOU >= 0.7
against the truth, 50 % over ten pings; recentring lengthened the run of right proposals from 3.1
to 3.5 pings on average (benchmarks/bench_propagate.py counts what that saves a reviewer).

Boxes are polar pixel edges, as everywhere: columns are beams (bearing), rows are range.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import cv2
import numpy as np

from app.core.errors import InputError
from app.core.geometry import SonarGeometry

Xyxy = tuple[float, float, float, float]


@dataclass(frozen=True)
class FollowParams:
    """How far an object may move between pings, and how alike its echo must stay."""

    max_speed_m_per_ping: float = 0.25
    max_turn_deg_per_ping: float = 4.0
    min_score: float = 0.3
    smooth_cells: float = 1.0
    margin_fraction: float = 0.5
    keep_first: float = 0.6
    recentre: float = 0.5

    def validate(self) -> None:
        for name in ("max_speed_m_per_ping", "max_turn_deg_per_ping", "smooth_cells"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InputError(f"{name} must be a positive number, got {value}", field=name)
        for name in ("min_score", "margin_fraction", "keep_first", "recentre"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 <= value <= 1):
                raise InputError(f"{name} must be between 0 and 1, got {value}", field=name)


@dataclass(frozen=True)
class Proposal:
    """The object's box in one next frame (its position in the frames given), with the match score."""

    frame: int
    box: Xyxy
    score: float
    shift_px: tuple[float, float]


@dataclass(frozen=True)
class Track:
    """Proposals for the frames in order, up to the first lost match; ``stopped`` says why it ended
    early (None when every frame got a proposal)."""

    proposals: list[Proposal] = field(default_factory=list)
    stopped: str | None = None
    stopped_frame: int | None = None


def _smoothed(frame: np.ndarray, sigma_rows: float, sigma_cols: float) -> np.ndarray:
    image = frame.astype(np.float32)
    if image.ndim == 3:
        image = image.mean(axis=2)
    return cv2.GaussianBlur(image, (0, 0), sigmaX=max(sigma_cols, 0.3), sigmaY=max(sigma_rows, 0.3))


def _window(box: Xyxy, geometry: SonarGeometry, params: FollowParams) -> tuple[float, float]:
    """Half-widths (cols, rows) of the search about the predicted box: the top speed, in pixels at
    the box's bearing and range, plus half a cell of rounding."""
    x0, _, x1, _ = box
    centre = (x0 + x1) / 2
    step_deg = float(np.interp(centre - 0.5, np.arange(geometry.n_beams), geometry.beam_width_deg()))
    range_m = max(float(geometry.range_m_at((box[1] + box[3]) / 2)), 0.2)
    # A sideways speed is a turn of speed/range radians: near objects sweep across beams fast.
    turn_deg = params.max_turn_deg_per_ping + math.degrees(params.max_speed_m_per_ping / range_m)
    cols = turn_deg / max(step_deg, 1e-6) + 1.0
    rows = params.max_speed_m_per_ping / geometry.range_step_m + 1.0
    return cols, rows


def follow_box(
    box: Xyxy,
    first: np.ndarray,
    frames: Iterable[np.ndarray],
    geometry: SonarGeometry,
    params: FollowParams | None = None,
) -> Track:
    """Re-find the object boxed by ``box`` in ``first`` in each of ``frames``, in order.

    ``frames`` is read lazily, one at a time, so a track lost early reads no more frames.
    """
    params = params or FollowParams()
    params.validate()
    height, width = first.shape[:2]
    x0, y0, x1, y1 = (float(v) for v in box)
    x0, y0, x1, y1 = max(x0, 0.0), max(y0, 0.0), min(x1, float(width)), min(y1, float(height))
    if not (all(math.isfinite(v) for v in (x0, y0, x1, y1)) and x1 - x0 >= 1 and y1 - y0 >= 1):
        raise InputError(
            f"box {x0:g},{y0:g}-{x1:g},{y1:g} is not inside the {width}x{height} sonar frame", field="box"
        )
    cell_rows = max(1.0, params.smooth_cells * 0.025 / geometry.range_step_m)
    sigma_rows, sigma_cols = cell_rows / 2, params.smooth_cells / 2
    box_w, box_h = x1 - x0, y1 - y0
    margin_c = max(2, int(round(params.margin_fraction * box_w)))
    margin_r = max(2, int(round(params.margin_fraction * box_h)))

    def patch(image: np.ndarray, bx: float, by: float) -> np.ndarray | None:
        c0, r0 = int(round(bx)) - margin_c, int(round(by)) - margin_r
        c1, r1 = int(round(bx + box_w)) + margin_c, int(round(by + box_h)) + margin_r
        c0, r0, c1, r1 = max(c0, 0), max(r0, 0), min(c1, width), min(r1, height)
        if c1 - c0 < 3 or r1 - r0 < 3:
            return None
        return image[r0:r1, c0:c1].copy()

    image = _smoothed(first, sigma_rows, sigma_cols)
    first_template = patch(image, x0, y0)
    if first_template is None or float(first_template.std()) < 1e-3:
        return Track([], "the box holds no echo to follow (a flat patch)", 0)
    template = first_template
    # Where the reviewer put the box about its echo: the box centre less the echo's centroid.
    anchor = _centroid(image, (x0, y0, x1, y1))
    offset = ((x0 + x1) / 2 - anchor[0], (y0 + y1) / 2 - anchor[1]) if anchor else (0.0, 0.0)
    velocity = (0.0, 0.0)
    out: list[Proposal] = []
    for index, frame in enumerate(frames):
        if frame.shape[:2] != (height, width):
            raise InputError(
                f"frame {index} is {frame.shape[1]}x{frame.shape[0]}, the first {width}x{height}",
                field="frames",
            )
        image = _smoothed(frame, sigma_rows, sigma_cols)
        # The template's corner: the box's less its margin (less than that at the frame's edge).
        off_c = x0 - max(int(round(x0)) - margin_c, 0)
        off_r = y0 - max(int(round(y0)) - margin_r, 0)
        half_c, half_r = _window((x0, y0, x1, y1), geometry, params)
        px, py = x0 + velocity[0] - off_c, y0 + velocity[1] - off_r  # predicted from the last motion
        th, tw = template.shape
        c0, r0 = max(0, math.floor(px - half_c)), max(0, math.floor(py - half_r))
        c1, r1 = min(width, math.ceil(px + tw + half_c)), min(height, math.ceil(py + th + half_r))
        region = image[r0:r1, c0:c1]
        if region.shape[0] < th or region.shape[1] < tw:
            return Track(out, "the object left the sonar frame", index)
        scores = np.nan_to_num(cv2.matchTemplate(region, template, cv2.TM_CCOEFF_NORMED), nan=-1.0)
        _, score, _, (bc, br) = cv2.minMaxLoc(scores)
        if score < params.min_score:
            return Track(
                out, f"lost: the best match scores {score:.2f}, under min_score {params.min_score:g}", index
            )
        # Sub-pixel peak (a parabola through the neighbours), so slow motion is not rounded away.
        nx = c0 + _subpixel(scores[br, max(bc - 1, 0) : bc + 2], bc) + off_c
        ny = r0 + _subpixel(scores[max(br - 1, 0) : br + 2, bc], br) + off_r
        if params.recentre > 0:
            centroid = _centroid(image, (nx, ny, nx + box_w, ny + box_h))
            if centroid is not None:
                cx, cy = centroid[0] + offset[0] - box_w / 2, centroid[1] + offset[1] - box_h / 2
                nx += params.recentre * (cx - nx)
                ny += params.recentre * (cy - ny)
        nx, ny = min(max(nx, 0.0), width - box_w), min(max(ny, 0.0), height - box_h)
        velocity = (nx - x0, ny - y0)
        x0, y0, x1, y1 = nx, ny, nx + box_w, ny + box_h
        out.append(Proposal(index, (x0, y0, x1, y1), float(score), velocity))
        fresh = patch(image, x0, y0)
        if fresh is not None and fresh.shape == first_template.shape:
            # Mostly the last look of the echo, partly the reviewer's: follows change, resists drift.
            template = (1 - params.keep_first) * fresh + params.keep_first * first_template
    return Track(out, None, None)


def _centroid(image: np.ndarray, box: Xyxy) -> tuple[float, float] | None:
    """The centroid of the echo in a box: its pixels above the median of the box and its margin."""
    x0, y0, x1, y1 = box
    w, h = x1 - x0, y1 - y0
    c0, r0 = max(0, int(x0 - w / 2)), max(0, int(y0 - h / 2))
    c1, r1 = min(image.shape[1], int(math.ceil(x1 + w / 2))), min(image.shape[0], int(math.ceil(y1 + h / 2)))
    if c1 <= c0 or r1 <= r0:
        return None
    near = image[r0:r1, c0:c1]
    level = float(np.median(near))
    b0, b1 = max(0, int(x0)), min(image.shape[1], int(math.ceil(x1)))
    a0, a1 = max(0, int(y0)), min(image.shape[0], int(math.ceil(y1)))
    inner = np.maximum(image[a0:a1, b0:b1] - level, 0.0)
    mass = float(inner.sum())
    if mass <= 0:
        return None
    rows, cols = np.mgrid[a0:a1, b0:b1]
    return float((inner * (cols + 0.5)).sum() / mass), float((inner * (rows + 0.5)).sum() / mass)


def _subpixel(values: np.ndarray, at: int) -> float:
    if values.size != 3:
        return float(at)
    left, centre, right = (float(v) for v in values)
    denom = left - 2 * centre + right
    if abs(denom) < 1e-9:
        return float(at)
    return at + max(-0.5, min(0.5, 0.5 * (left - right) / denom))
