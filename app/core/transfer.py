"""Optical-to-sonar box transfer of paper III.C (connected component analysis).

Each optical box gives a band of sonar columns through its azimuth; in the preprocessed (closed)
frame the rows with occupancy inside the band form range clusters; a cluster is kept when it runs
for more than ``min_run`` rows and does not spill far outside the band; one cluster is chosen
(the nearest, as in the paper, or the one matching the range the optical box size implies) and
the connected component that best covers band x cluster becomes the sonar box, with the class.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import multiprocessing
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from app.core.boxes import Box
from app.core.errors import InputError
from app.core.geometry import SonarGeometry
from app.core.optics import CameraModel
from app.core.params import TransferParams
from app.core.preprocess import (
    Stages,
    _beam_step_deg,
    _segments,
    check_sonar_image,
    grown_from_seeds,
    preprocess,
)

if TYPE_CHECKING:
    from app.core.bundle import Bundle


@dataclass
class SonarDetection:
    box: Box
    optical_index: int
    col_range: tuple[float, float]
    range_m: tuple[float, float]
    bearing_deg: tuple[float, float]

    def as_dict(self) -> dict[str, object]:
        out = self.box.as_dict()
        out.update(
            optical_index=self.optical_index,
            col_range=list(self.col_range),
            range_m=list(self.range_m),
            bearing_deg=list(self.bearing_deg),
        )
        return out


@dataclass
class Miss:
    optical_index: int
    label: str
    reason: str
    col_range: tuple[float, float] | None

    def as_dict(self) -> dict[str, object]:
        return {
            "optical_index": self.optical_index,
            "class": self.label,
            "reason": self.reason,
            "col_range": list(self.col_range) if self.col_range is not None else None,
        }


@dataclass
class TransferResult:
    boxes: list[SonarDetection]
    misses: list[Miss]
    bands: list[tuple[float, float]]  # per optical box (or azimuth), the sonar column band searched
    stages: Stages

    def as_dict(self) -> dict[str, object]:
        return {
            "boxes": [b.as_dict() for b in self.boxes],
            "misses": [m.as_dict() for m in self.misses],
            "bands": [list(b) for b in self.bands],
        }


Candidate = tuple[float, tuple[int, int, int, int]]  # (score, box) of one echo, for ranking


@dataclass
class _Request:
    label: str
    band: tuple[float, float]  # column edges, unclipped
    expected_range_m: float | None
    score: float | None
    shared: bool = False  # another optical box's band overlaps this one


def optical_band(
    box: Box, camera: CameraModel, geometry: SonarGeometry, params: TransferParams
) -> tuple[float, float]:
    """Sonar column edges [c0, c1) covered by an optical box (raw distorted pixels)."""
    if params.mapping == "linear":
        # Paper: normalised x of the undistorted box times the sonar image width.
        ux0, _, ux1, _ = camera.undistort_box(box.xyxy)
        ux0, ux1 = min(max(ux0, 0.0), camera.width), min(max(ux1, 0.0), camera.width)
        return ux0 / camera.width * geometry.n_beams, ux1 / camera.width * geometry.n_beams
    az0, az1 = camera.box_azimuth_deg(box.xyxy)
    return bearing_band(az0, az1, geometry)


def bearing_band(az0_deg: float, az1_deg: float, geometry: SonarGeometry) -> tuple[float, float]:
    """Column edges of a camera-azimuth interval; yaw_offset_deg = sonar boresight - camera boresight."""
    lo, hi = sorted((az0_deg, az1_deg))
    c0 = float(geometry.x_at_bearing(lo - geometry.yaw_offset_deg))
    c1 = float(geometry.x_at_bearing(hi - geometry.yaw_offset_deg))
    return c0, c1


def in_camera_view(
    references: list[Box],
    optical_truth: list[Box],
    camera: CameraModel,
    geometry: SonarGeometry,
    *,
    tolerance_deg: float = 1.0,
) -> list[bool]:
    """Per sonar reference box: does the paired optical frame show an object of its class over its columns?

    A sonar labeller "looking at the corresponding optical images" (paper II.C) can only label what
    the camera shows; objects outside the camera's view or past its visibility are counted apart.
    ``tolerance_deg`` allows for the lever-arm parallax and the time gap between the two frames.
    """
    bands: dict[str, list[tuple[float, float]]] = {}
    for box in optical_truth:
        az0, az1 = camera.box_azimuth_deg(box.xyxy)
        bands.setdefault(box.label, []).append(
            bearing_band(az0 - tolerance_deg, az1 + tolerance_deg, geometry)
        )
    return [any(c0 < ref.x1 and ref.x0 < c1 for c0, c1 in bands.get(ref.label, [])) for ref in references]


def expected_range_m(box: Box, camera: CameraModel, class_sizes_m: dict[str, float]) -> float | None:
    """Range at which an object of the class's size subtends the optical box (None if size unknown)."""
    size = class_sizes_m.get(box.label)
    if size is None:
        return None
    x0, y0, x1, y1 = box.xyxy
    corners = camera.normalised(
        np.array(
            [
                [x0, y0],
                [x1, y0],
                [x0, y1],
                [x1, y1],
                [(x0 + x1) / 2, y0],
                [(x0 + x1) / 2, y1],
                [x0, (y0 + y1) / 2],
                [x1, (y0 + y1) / 2],
            ]
        )
    )
    az = np.arctan(corners[:, 0])
    el = np.arctan(corners[:, 1])
    extent_rad = max(float(az.max() - az.min()), float(el.max() - el.min()))
    if extent_rad <= 1e-6:
        return None
    return size / (2.0 * math.tan(extent_rad / 2.0))


def transfer(
    image: np.ndarray,
    geometry: SonarGeometry,
    optical_boxes: list[Box],
    camera: CameraModel,
    params: TransferParams,
    *,
    stages: Stages | None = None,
) -> TransferResult:
    """Sonar boxes for the optical boxes of the paired frame."""
    requests: list[_Request] = []
    for index, box in enumerate(optical_boxes):
        values = box.xyxy
        if not all(math.isfinite(v) for v in values):
            raise InputError(
                f"optical box #{index}: coordinates must be finite numbers, got {values}",
                field="optical_boxes",
            )
        if box.x1 <= box.x0 or box.y1 <= box.y0:
            raise InputError(
                f"optical box #{index}: reversed or empty box {values}; need x0 < x1 and y0 < y1",
                field="optical_boxes",
            )
        if box.x1 <= 0 or box.y1 <= 0 or box.x0 >= camera.width or box.y0 >= camera.height:
            raise InputError(
                f"optical box #{index}: {values} lies outside the {camera.width}x{camera.height} "
                "optical frame",
                field="optical_boxes",
            )
        clipped = Box(
            max(box.x0, 0.0),
            max(box.y0, 0.0),
            min(box.x1, float(camera.width)),
            min(box.y1, float(camera.height)),
            box.label,
            box.score,
        )
        prior = (
            expected_range_m(clipped, camera, {**params.class_sizes_m, **params.prior_sizes_m})
            if params.cluster_choice == "range_prior"
            else None
        )
        requests.append(
            _Request(box.label, optical_band(clipped, camera, geometry, params), prior, box.score)
        )
    return _run(image, geometry, requests, params, stages)


def transfer_azimuths(
    image: np.ndarray,
    geometry: SonarGeometry,
    azimuths: list[tuple[str, float, float]],
    params: TransferParams,
    *,
    stages: Stages | None = None,
) -> TransferResult:
    """Sonar boxes for explicit camera-azimuth intervals ``(class, deg0, deg1)``; no range prior."""
    requests = []
    for index, (label, deg0, deg1) in enumerate(azimuths):
        if not (math.isfinite(deg0) and math.isfinite(deg1)):
            raise InputError(f"azimuth #{index}: degrees must be finite numbers", field="azimuth")
        if deg1 <= deg0:
            raise InputError(f"azimuth #{index}: need DEG0 < DEG1, got {deg0} and {deg1}", field="azimuth")
        requests.append(_Request(label, bearing_band(deg0, deg1, geometry), None, None))
    return _run(image, geometry, requests, params, stages)


def _run(
    image: np.ndarray,
    geometry: SonarGeometry,
    requests: list[_Request],
    params: TransferParams,
    stages: Stages | None,
) -> TransferResult:
    for request in requests:
        request.shared = any(o is not request and _bands_overlap(o, request) for o in requests)
    if stages is None:
        stages = preprocess(image, geometry, params)
    else:
        check_sonar_image(stages.closed, geometry, name="closed stage")
    finder = _ComponentFinder(stages.closed)
    boxes: list[SonarDetection] = []
    misses: list[Miss] = []
    bands = [r.band for r in requests]
    candidates = [_find(stages, geometry, request, params, finder) for request in requests]
    chosen = _assign(requests, candidates)
    for index, request in enumerate(requests):
        found = candidates[index]
        if isinstance(found, list):
            found = found[chosen[index]][1]
        if isinstance(found, str):
            misses.append(Miss(index, request.label, found, request.band))
            continue
        x0, y0, x1, y1 = found
        box = Box(float(x0), float(y0), float(x1), float(y1), request.label, request.score)
        range_m = (max(float(geometry.range_m_at(y0)), 0.0), float(geometry.range_m_at(y1)))
        bearing_deg = (float(geometry.bearing_deg_at(x0)), float(geometry.bearing_deg_at(x1)))
        boxes.append(SonarDetection(box, index, request.band, range_m, bearing_deg))
    return TransferResult(boxes, misses, bands, stages)


# Two echo boxes are one echo when the smaller lies this much inside the other (a pot's choice
# that is only a piece of the diver's echo is the diver's).
_SAME_ECHO_OVERLAP = 0.5
# How much a choice that gives two optical boxes the same echo counts against an assignment.
_SAME_ECHO_PENALTY = 0.3
_MAX_JOINT_CANDIDATES = 4
_MAX_JOINT_REQUESTS = 6


def _assign(
    requests: list[_Request], candidates: list[tuple[int, int, int, int] | list[Candidate] | str]
) -> list[int]:
    """Per request, which of its ranked echo candidates to keep (0: its best).

    Optical boxes whose azimuth bands overlap (``shared``) are chosen together: each object the
    camera shows has its own echo, so the assignment with the best product of scores wins, and
    one that hands two boxes the same echo counts only as a last resort (a duplicate detection).
    """
    chosen = [0] * len(requests)
    ranked = {i: c[:_MAX_JOINT_CANDIDATES] for i, c in enumerate(candidates) if isinstance(c, list)}
    seen: set[int] = set()
    for start in ranked:
        if start in seen or not requests[start].shared:
            continue
        group, stack = [], [start]
        while stack:  # the requests linked to this one through overlapping bands
            i = stack.pop()
            if i in seen:
                continue
            seen.add(i)
            group.append(i)
            stack += [j for j in ranked if j not in seen and _bands_overlap(requests[i], requests[j])]
        if len(group) < 2 or len(group) > _MAX_JOINT_REQUESTS:
            continue
        best_value, best_pick = -math.inf, None
        for pick in itertools.product(*(range(len(ranked[i])) for i in group)):
            value = 0.0
            for k, (i, choice) in enumerate(zip(group, pick, strict=True)):
                score, box = ranked[i][choice]
                # Relative to the box's own best echo: scores of different classes do not compare.
                value += math.log(max(score, 1e-12) / max(ranked[i][0][0], 1e-12))
                for j, other in zip(group[:k], pick[:k], strict=True):
                    if _overlap(box, ranked[j][other][1]) > _SAME_ECHO_OVERLAP:
                        value += math.log(_SAME_ECHO_PENALTY)
            if value > best_value:
                best_value, best_pick = value, pick
        if best_pick is not None:
            for i, choice in zip(group, best_pick, strict=True):
                chosen[i] = choice
    return chosen


def _bands_overlap(a: _Request, b: _Request) -> bool:
    return a.band[0] < b.band[1] and b.band[0] < a.band[1]


def _overlap(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> float:
    """The share of the smaller box that lies inside the other one."""
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    if w <= 0 or h <= 0:
        return 0.0
    inter = w * h
    return inter / min((a[2] - a[0]) * (a[3] - a[1]), (b[2] - b[0]) * (b[3] - b[1]))


class _ComponentFinder:
    """Connected components of the closed frame, labelled once, on first need."""

    def __init__(self, closed: np.ndarray) -> None:
        self.closed = closed
        self.labels: np.ndarray | None = None
        self.stats: np.ndarray | None = None

    def get(self) -> tuple[np.ndarray, np.ndarray]:
        if self.labels is None or self.stats is None:
            _, labels, stats, _ = cv2.connectedComponentsWithStats(
                self.closed, connectivity=8, ltype=cv2.CV_32S
            )
            self.labels, self.stats = labels, stats
        return self.labels, self.stats


def _find(
    stages: Stages,
    geometry: SonarGeometry,
    request: _Request,
    params: TransferParams,
    finder: _ComponentFinder,
) -> tuple[int, int, int, int] | list[Candidate] | str:
    """Box (integer pixel edges) for one band, candidates best first (``blob``), or why there is none."""
    closed = stages.closed
    n_rows, n_cols = closed.shape
    c0, c1 = request.band
    if params.range_method == "blob" and (c1 <= 0 or c0 >= n_cols):
        # Just past the sector's edge: lever-arm parallax and the time between the two frames can
        # still put the object's echo on the edge beams.
        reach = params.blob_margin_deg / _beam_step_deg(geometry)
        if -reach < c1 <= 0:
            request = dataclasses.replace(request, band=(0.0, min(reach, c1 - c0)))
        elif n_cols <= c0 < n_cols + reach:
            request = dataclasses.replace(request, band=(n_cols - min(reach, c1 - c0), float(n_cols)))
        c0, c1 = request.band
    col0 = int(math.floor(max(c0, 0.0)))
    col1 = int(math.ceil(min(c1, float(n_cols))))
    if c1 <= 0 or c0 >= n_cols or col1 <= col0:
        return "outside the sonar field of view"
    if stages.note and not np.any(stages.binarised):
        return stages.note
    if params.range_method == "profile":
        return _find_by_profile(stages, geometry, request, params, col0, col1)
    if params.range_method == "blob":
        return _find_by_blob(stages, geometry, request, params, col0, col1)
    band = closed[:, col0:col1]
    nonzero_rows = band.max(axis=1) > 0
    if not nonzero_rows.any():
        return "no occupied pixels in the azimuth band"
    range_step = geometry.range_step_m
    beam_step = _beam_step_deg(geometry)
    min_run = params.min_run(range_step)
    segments = _segments(nonzero_rows)
    gap_m = params.merge_gap(request.label)
    if gap_m > 0:
        segments = _merge(segments, int(round(gap_m / range_step)))
    runs = [(a, b) for a, b in segments if b - a > min_run]
    if not runs:
        return f"no range cluster longer than {min_run} rows in the azimuth band"
    outside = params.outside(beam_step)
    kept: list[tuple[int, int]] = []
    for start, end in runs:
        spill = np.zeros(end - start, dtype=bool)
        left_lo = col0 - outside - 1
        if left_lo >= 0:
            spill |= np.all(closed[start:end, left_lo:col0] == 255, axis=1)
        right_hi = col1 + outside + 1
        if right_hi <= n_cols:
            spill |= np.all(closed[start:end, col1:right_hi] == 255, axis=1)
        if np.count_nonzero(spill) <= params.outside_row_fraction * (end - start) and not (
            params.outside_row_fraction == 0 and spill.any()
        ):
            kept.append((start, end))
    if not kept:
        return f"every range cluster extends more than {outside} columns outside the azimuth band"
    evidence = [float(np.count_nonzero(band[a:b])) for a, b in kept]
    chosen = _choose(kept, geometry, request, params, evidence)
    if chosen is None:
        return _TOO_NEAR
    start, end = chosen
    labels, stats = finder.get()
    counts = np.bincount(labels[start:end, col0:col1].ravel(), minlength=stats.shape[0])
    counts[0] = 0
    component = int(np.argmax(counts))
    x, y, w, h = (int(v) for v in stats[component, :4])
    x0, y0, x1, y1 = x, y, x + w, y + h
    if params.box_rows == "cluster":
        y0, y1 = start, end
    if params.trim_bearing_deg is not None:
        margin = int(round(params.trim_bearing_deg / beam_step))
        x0, x1 = max(x0, col0 - margin), min(x1, col1 + margin)
        if x1 <= x0:
            x0, x1 = col0, col1
    return x0, y0, x1, y1


_TOO_NEAR = "every range cluster is much nearer than the optical box size implies for its class"


def _find_by_profile(
    stages: Stages, geometry: SonarGeometry, request: _Request, params: TransferParams, col0: int, col1: int
) -> tuple[int, int, int, int] | str:
    """Range extent from the band's contrast profile; the box spans the band's columns."""
    if stages.row_median is None or stages.row_spread is None:
        raise InputError(
            "the stages were made without row statistics; preprocess with range_method='profile'"
        )
    n_cols = stages.brightened.shape[1]
    range_step = geometry.range_step_m
    floor = max(stages.background_std, 0.5)
    spread = np.maximum(stages.row_spread, floor)[:, None]
    median = stages.row_median[:, None]

    def contrast(lo: int, hi: int) -> np.ndarray:
        block = stages.brightened[:, lo:hi].astype(np.float32)
        return np.asarray(((block - median) / spread).mean(axis=1), dtype=np.float32)

    def contrast_block(r0: int, r1: int, lo: int, hi: int) -> np.ndarray:
        block = stages.brightened[r0:r1, lo:hi].astype(np.float32)
        return np.asarray((block - median[r0:r1]) / spread[r0:r1], dtype=np.float32)

    window = max(1, int(round(params.profile_smooth_m / range_step)))
    inside = cv2.blur(contrast(col0, col1).reshape(-1, 1), (1, window)).ravel()
    outside_cols = max(1, params.outside(_beam_step_deg(geometry)))
    left = (max(0, col0 - 2 * outside_cols), max(0, col0 - outside_cols))
    right = (min(n_cols, col1 + outside_cols), min(n_cols, col1 + 2 * outside_cols))
    sides = [cv2.blur(contrast(a, b).reshape(-1, 1), (1, window)).ravel() for a, b in (left, right) if b > a]
    segments = _segments(inside > params.profile_sigma_by_class.get(request.label, params.profile_sigma))
    gap_m = params.merge_gap(request.label)
    if gap_m > 0:
        segments = _merge(segments, int(round(gap_m / range_step)))
    min_run = params.min_run(range_step)
    runs = [(a, b) for a, b in segments if b - a > min_run]
    if not runs:
        return f"no range segment of the azimuth band stands out from its rows (over {min_run} rows)"
    kept = []
    evidence = []
    for start, end in runs:
        own = float(inside[start:end].mean())
        spill = max((float(side[start:end].mean()) for side in sides), default=0.0)
        if spill < params.profile_outside_ratio * own:
            kept.append((start, end))
            evidence.append(own * (end - start) * range_step)
    if not kept:
        return "every bright range segment continues outside the azimuth band (sidelobes or seabed)"
    chosen = _choose(kept, geometry, request, params, evidence)
    if chosen is None:
        return _TOO_NEAR
    start, end = chosen
    if params.profile_peak_fraction > 0:
        # The object's own rows: those within a fraction of the segment's peak contrast.
        strong = np.flatnonzero(
            inside[start:end] >= params.profile_peak_fraction * float(inside[start:end].max())
        )
        start, end = start + int(strong[0]), start + int(strong[-1]) + 1
    size_m = params.class_sizes_m.get(request.label)
    if params.max_extent_factor is not None and size_m is not None:
        # A segment far longer than the object (rope, weight, seabed behind it): keep the
        # strongest stretch of the object's own length.
        longest = max(1, int(round(params.max_extent_factor * size_m / range_step)))
        if end - start > longest:
            stretch = np.asarray(inside[start:end], dtype=np.float64)
            sums = np.convolve(stretch, np.ones(longest), mode="valid")
            start += int(np.argmax(sums))
            end = start + longest
    if params.refine_margin_deg is None:
        return col0, start, col1, end
    return _refine(stages, geometry, params, contrast_block, col0, col1, start, end)


def _find_by_blob(
    stages: Stages, geometry: SonarGeometry, request: _Request, params: TransferParams, col0: int, col1: int
) -> list[Candidate] | str:
    """Echo candidates, best first, from the closed stage of ``range_method="blob"``.

    A cluster is a run of rows where the band holds echo: joined over the class's gap
    (``merge_gap``), or, for classes not joined, cut at deep dips (``split_valley_ratio``). It
    scores its contrast times length times the range prior, times its fit to the band, times
    ``blob_spill_factor`` when the contrast just outside the band reaches ``profile_outside_ratio``
    of its own. Its box is the echo connected to the band within its rows and ``blob_margin_deg``.
    """
    cmap = stages.contrast
    if cmap is None:
        raise InputError("the stages were made without a contrast map; preprocess with range_method='blob'")
    closed = stages.closed
    n_cols = closed.shape[1]
    range_step = geometry.range_step_m
    beam_step = _beam_step_deg(geometry)
    segments = _segments(closed[:, col0:col1].max(axis=1) > 0)
    inside = cmap[:, col0:col1].max(axis=1)
    gap_m = params.merge_gap(request.label)
    if gap_m > 0:
        segments = _merge(segments, int(round(gap_m / range_step)))
    elif params.split_valley_ratio > 0:
        segments = _split_at_valleys(segments, inside, params.split_valley_ratio)
    min_rows = max(1, int(round(params.blob_min_m / range_step)))
    runs = [(a, b) for a, b in segments if b - a >= min_rows]
    if not runs:
        return "no echo in the azimuth band stands out from its rows"
    outside_cols = max(1, params.outside(beam_step))
    sides = [
        cmap[:, a:b].max(axis=1)
        for a, b in (
            (max(0, col0 - 2 * outside_cols), max(0, col0 - outside_cols)),
            (min(n_cols, col1 + outside_cols), min(n_cols, col1 + 2 * outside_cols)),
        )
        if b > a
    ]
    either = params.blob_side_test == "either" or (params.blob_side_test == "shared" and request.shared)
    kept = []
    evidence = []
    spilling = []
    for start, end in runs:
        own = float(np.maximum(inside[start:end], 0).mean())
        values = [float(np.maximum(side[start:end], 0).mean()) for side in sides]
        spill = (max if either else min)(values, default=0.0)
        if spill < params.profile_outside_ratio * own or params.blob_spill_factor > 0:
            # An echo going on beside the band may still be an object with a neighbour next to
            # it: kept with its score cut by blob_spill_factor, for when nothing better is there.
            kept.append((start, end))
            evidence.append(own * (end - start) * range_step)
            spilling.append(spill >= params.profile_outside_ratio * own)
    if not kept:
        return "every echo in the azimuth band continues outside it (sidelobes or seabed)"
    scores = _scores(kept, geometry, request, params, evidence)
    for i, spills in enumerate(spilling):
        if spills and scores[i] is not None:
            scores[i] = (scores[i] or 0.0) * params.blob_spill_factor
    boxes = [_blob_box(stages, geometry, request, params, col0, col1, inside, *run) for run in kept]
    c0, c1 = request.band
    fits = [max(0.0, min(b[2], c1) - max(b[0], c0)) / (max(b[2], c1) - min(b[0], c0)) for b in boxes]
    if params.band_fit_power > 0:
        # The object's echo spans the bearings its optical box does; a neighbour's echo that only
        # reaches into the band is someone else's.
        for i, fit in enumerate(fits):
            if scores[i] is not None:
                scores[i] = (scores[i] or 0.0) * fit**params.band_fit_power
    ranked = sorted((i for i, v in enumerate(scores) if v is not None), key=lambda i: -(scores[i] or 0.0))
    if not ranked:
        return _TOO_NEAR
    if params.prior_nearest_fraction > 0:
        # What the camera shows is in front: the nearest echo that scores nearly as well wins, if
        # it lies at most prior_nearest_within_m before the best (a mooring's line and weight lie
        # just behind its object; a float, a rock or a diver well in front is something else).
        # Where another optical box shares the bearings and that echo is its object's, the joint
        # choice (_assign) gives it to that box.
        best = scores[ranked[0]] or 0.0
        reach_m = math.inf if params.prior_nearest_within_m is None else params.prior_nearest_within_m
        near = min(
            (
                i
                for i in ranked
                if (scores[i] or 0.0) >= params.prior_nearest_fraction * best
                and (kept[ranked[0]][0] - kept[i][1]) * geometry.range_step_m <= reach_m
            ),
            key=lambda i: kept[i][0],
            default=ranked[0],
        )
        ranked.remove(near)
        ranked.insert(0, near)
        scores[near] = best  # it wins: as good as the best, for the joint choice too
    return [(float(scores[i] or 0.0), boxes[i]) for i in ranked]


def _blob_box(
    stages: Stages,
    geometry: SonarGeometry,
    request: _Request,
    params: TransferParams,
    col0: int,
    col1: int,
    inside: np.ndarray,
    start: int,
    end: int,
) -> tuple[int, int, int, int]:
    """The echo of a chosen range cluster: cut to the class size, then the closed-stage blob."""
    closed = stages.closed
    n_cols = closed.shape[1]
    range_step = geometry.range_step_m
    beam_step = _beam_step_deg(geometry)
    size_m = params.class_sizes_m.get(request.label)
    if params.max_extent_factor is not None and size_m is not None:
        # Far longer than the object (rope, weight, seabed behind it): keep its strongest stretch.
        longest = max(1, int(round(params.max_extent_factor * size_m / range_step)))
        if end - start > longest:
            stretch = np.maximum(np.asarray(inside[start:end], dtype=np.float64), 0)
            sums = np.convolve(stretch, np.ones(longest), mode="valid")
            start += int(np.argmax(sums))
            end = start + longest
    margin = max(1, int(round(params.blob_margin_deg / beam_step)))
    lo, hi = max(0, col0 - margin), min(n_cols, col1 + margin)
    window = closed[start:end, lo:hi] > 0
    seeds = np.zeros_like(window)
    seeds[:, col0 - lo : col1 - lo] = window[:, col0 - lo : col1 - lo]
    if not seeds.any():
        return col0, start, col1, end
    grown = grown_from_seeds(seeds, window)
    rows = np.flatnonzero(grown.any(axis=1))
    cols = np.flatnonzero(grown.any(axis=0))
    return lo + int(cols[0]), start + int(rows[0]), lo + int(cols[-1]) + 1, start + int(rows[-1]) + 1


def _refine(
    stages: Stages,
    geometry: SonarGeometry,
    params: TransferParams,
    contrast_block: Callable[[int, int, int, int], np.ndarray],
    col0: int,
    col1: int,
    start: int,
    end: int,
) -> tuple[int, int, int, int]:
    """Shrink or widen the box to the object's own returns: columns, then rows, above a share of the peak.

    The optical band is only as good as the detector's box edges, the lever-arm parallax and the
    time gap; the echo itself shows where the object is across the beams once its range is known.
    """
    n_cols = stages.brightened.shape[1]
    margin_deg = params.refine_margin_deg or 0.0
    margin = max(1, int(round(margin_deg / _beam_step_deg(geometry))))
    lo, hi = max(0, col0 - margin), min(n_cols, col1 + margin)
    block = contrast_block(start, end, lo, hi)  # (rows, cols) in robust row sigmas
    beam_cols = max(1, int(round(params.refine_smooth_deg / _beam_step_deg(geometry))))
    across = cv2.blur(block.mean(axis=0).reshape(1, -1), (beam_cols, 1)).ravel()
    inner = across[col0 - lo : col1 - lo]
    peak_at = col0 - lo + int(np.argmax(inner)) if inner.size else int(np.argmax(across))
    keep = across >= params.refine_fraction * float(across[peak_at])
    a = b = peak_at
    while a > 0 and keep[a - 1]:
        a -= 1
    while b + 1 < keep.size and keep[b + 1]:
        b += 1
    x0, x1 = lo + a, lo + b + 1
    along = block[:, a : b + 1].mean(axis=1)
    range_rows = max(1, int(round(params.profile_smooth_m / geometry.range_step_m)))
    along = cv2.blur(along.reshape(-1, 1).astype(np.float32), (1, range_rows)).ravel()
    strong = np.flatnonzero(along >= params.refine_row_fraction * float(along.max()))
    y0, y1 = start + int(strong[0]), start + int(strong[-1]) + 1
    if x1 - x0 < 1 or y1 - y0 < 1:
        return col0, start, col1, end
    return x0, y0, x1, y1


def _split_at_valleys(
    segments: list[tuple[int, int]], profile: np.ndarray, ratio: float
) -> list[tuple[int, int]]:
    """Cut runs at their deepest valley, again and again, while it falls below ``ratio`` of the
    lower of the peaks on its two sides: two reflectors, one behind the other."""
    out: list[tuple[int, int]] = []
    todo = list(segments)
    while todo:
        start, end = todo.pop()
        seg = np.asarray(profile[start:end], dtype=np.float64)
        if seg.size < 3:
            out.append((start, end))
            continue
        left = np.maximum.accumulate(seg)[:-2]
        right = np.maximum.accumulate(seg[::-1])[::-1][2:]
        depth = seg[1:-1] / np.maximum(np.minimum(left, right), 1e-9)
        v = int(np.argmin(depth))
        if depth[v] < ratio:
            todo += [(start, start + v + 1), (start + v + 1, end)]
        else:
            out.append((start, end))
    return sorted(out)


def _merge(segments: list[tuple[int, int]], gap_rows: int) -> list[tuple[int, int]]:
    """Join runs separated by at most ``gap_rows`` empty rows (one object's returns often break up)."""
    merged: list[tuple[int, int]] = []
    for start, end in segments:
        if merged and start - merged[-1][1] <= gap_rows:
            merged[-1] = (merged[-1][0], end)
        else:
            merged.append((start, end))
    return merged


def _scores(
    runs: list[tuple[int, int]],
    geometry: SonarGeometry,
    request: _Request,
    params: TransferParams,
    evidence: list[float],
) -> list[float | None]:
    """Per cluster: evidence times the range prior, log-normal about the expected range
    (``prior_sigma`` in natural-log units); None for clusters nearer than ``prior_tolerance`` x the
    expected range. Without a prior ("nearest", or no class size), the nearest scores highest."""
    if params.cluster_choice == "nearest" or request.expected_range_m is None:
        return [float(len(runs) - i) for i in range(len(runs))]
    expected = request.expected_range_m
    out: list[float | None] = []
    for (a, b), weight in zip(runs, evidence, strict=True):
        centre = float(geometry.range_m_at((a + b) / 2))
        if centre < params.prior_tolerance * expected:
            out.append(None)
            continue
        log_ratio = math.log(max(centre, 1e-3) / expected)
        out.append(
            max(weight, 1e-9) ** params.prior_evidence_power
            * math.exp(-0.5 * (log_ratio / params.prior_sigma) ** 2)
        )
    return out


def _choose(
    runs: list[tuple[int, int]],
    geometry: SonarGeometry,
    request: _Request,
    params: TransferParams,
    evidence: list[float],
) -> tuple[int, int] | None:
    """The nearest cluster (paper), or the best by evidence times the optical size prior
    (``_scores``); None when every cluster is implausibly near."""
    scores = _scores(runs, geometry, request, params, evidence)
    plausible = [i for i, v in enumerate(scores) if v is not None]
    if not plausible:
        return None
    return runs[max(plausible, key=lambda i: scores[i] or 0.0)]


@dataclass
class PairResult:
    """The transfer result of one sonar frame of a bundle (no stage images, to stay small)."""

    sonar_index: int
    optical_index: int  # -1 when unpaired
    boxes: list[SonarDetection]
    misses: list[Miss]
    bands: list[tuple[float, float]]
    optical_boxes: list[Box] | None


_WORKER: dict[str, object] = {}


def _worker_init(root: str, params: TransferParams) -> None:
    from app.core.bundle import load_bundle

    cv2.setNumThreads(1)  # one process per core; OpenCV threads would only compete
    _WORKER["bundle"] = load_bundle(Path(root), check_images=False)
    _WORKER["params"] = params


def _label_one(bundle: Bundle, params: TransferParams, sonar_index: int, optical_index: int) -> PairResult:
    sonar_rec = bundle.sonar_frames[sonar_index]
    if optical_index < 0:
        return PairResult(sonar_index, -1, [], [], [], None)
    optical_rec = bundle.optical_frames[optical_index]
    optical_boxes = bundle.optical_boxes(optical_rec)
    if not optical_boxes:
        return PairResult(sonar_index, optical_index, [], [], [], optical_boxes)
    image = bundle.read_sonar(sonar_rec)
    result = transfer(image, bundle.geometry(), optical_boxes, bundle.camera, params)
    return PairResult(sonar_index, optical_index, result.boxes, result.misses, result.bands, optical_boxes)


def _worker_run(task: tuple[int, int]) -> PairResult:
    bundle: Bundle = _WORKER["bundle"]  # type: ignore[assignment]
    params = _WORKER["params"]
    assert isinstance(params, TransferParams)
    return _label_one(bundle, params, *task)


def label_bundle(
    bundle: Bundle,
    params: TransferParams,
    *,
    max_gap_s: float = 0.05,
    workers: int = 1,
    indices: list[int] | None = None,
) -> Iterator[PairResult]:
    """Transfer the optical boxes of every paired sonar frame, in sonar order, over ``workers`` processes."""
    from app.core.bundle import pair_bundle

    pairing = pair_bundle(bundle, max_gap_s)
    order = indices if indices is not None else list(range(len(bundle.sonar_frames)))
    tasks = [(i, int(pairing.optical_index[i])) for i in order]
    if workers <= 1 or len(tasks) < 2 * workers:
        for task in tasks:
            yield _label_one(bundle, params, *task)
        return
    context = multiprocessing.get_context("spawn" if sys.platform == "darwin" else "forkserver")
    with context.Pool(workers, initializer=_worker_init, initargs=(str(bundle.root), params)) as pool:
        yield from pool.imap(_worker_run, tasks, chunksize=8)
