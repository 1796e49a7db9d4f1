"""The transfer of one pair: optical boxes (or azimuths) -> bands -> candidates -> one box each."""

from __future__ import annotations

import math

import numpy as np

from app.core.boxes import Box
from app.core.errors import InputError
from app.core.geometry import SonarGeometry
from app.core.optics import CameraModel
from app.core.params import TransferParams
from app.core.preprocess import Stages, check_sonar_image, preprocess
from app.core.transfer.assign import assign
from app.core.transfer.band import Request, bands_overlap, bearing_band, expected_range_m, optical_band
from app.core.transfer.find import ComponentFinder, search
from app.core.transfer.results import Miss, SonarDetection, TransferResult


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
    requests: list[Request] = []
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
            expected_range_m(clipped, camera, params.class_sizes_m)
            if params.cluster_choice == "range_prior"
            else None
        )
        requests.append(Request(box.label, optical_band(clipped, camera, geometry, params), prior, box.score))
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
        requests.append(Request(label, bearing_band(deg0, deg1, geometry), None, None))
    return _run(image, geometry, requests, params, stages)


def _run(
    image: np.ndarray,
    geometry: SonarGeometry,
    requests: list[Request],
    params: TransferParams,
    stages: Stages | None,
) -> TransferResult:
    for request in requests:
        request.shared = any(o is not request and bands_overlap(o, request) for o in requests)
    if stages is None:
        stages = preprocess(image, geometry, params)
    else:
        check_sonar_image(stages.closed, geometry, name="closed stage")
    finder = ComponentFinder(stages.closed)
    searches = [search(stages, geometry, request, params, finder) for request in requests]
    chosen = assign(requests, searches)
    boxes: list[SonarDetection] = []
    misses: list[Miss] = []
    for index, (request, found) in enumerate(zip(requests, searches, strict=True)):
        if not found.found:
            misses.append(Miss(index, request.label, found.reason, request.band))
            continue
        pick = found.candidates[chosen[index]]
        others = [c.score for i, c in enumerate(found.candidates) if i != chosen[index]]
        # Scores grow as energy x peak (about the square of an echo's strength): compare strengths.
        margin = 1.0 - math.sqrt(min(1.0, max(others, default=0.0) / max(pick.score, 1e-12)))
        confidence = math.sqrt(max(0.0, min(1.0, pick.contrast)) * margin)
        x0, y0, x1, y1 = pick.box
        box = Box(float(x0), float(y0), float(x1), float(y1), request.label, request.score)
        range_m = (max(float(geometry.range_m_at(y0)), 0.0), float(geometry.range_m_at(y1)))
        bearing_deg = (float(geometry.bearing_deg_at(x0)), float(geometry.bearing_deg_at(x1)))
        boxes.append(SonarDetection(box, index, request.band, range_m, bearing_deg, confidence))
    return TransferResult(boxes, misses, [r.band for r in requests], stages)
