"""Images for the pages: stored frames, fan views, undistorted frames, preprocessing stages, thumbnails.

Everything derived is cached on disk under a key that names its inputs, which is also the ETag.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from sqlalchemy import select
from sqlmodel import Session, col

from app.config import Settings
from app.core.errors import InputError
from app.core.geometry import polar_box_to_fan, polar_to_fan
from app.core.optics import CameraModel
from app.core.preprocess import STAGES, preprocess
from app.image_store import ImageStore
from app.models import Box, BoxSource, Modality, OpticalFrame, Pair, SonarFrame, Survey
from app.services.autolabel import pair_params, params_digest, read_grey, resolve_params
from app.services.pairs import get_pair
from app.services.surveys import survey_geometry

View = Literal["polar", "fan"]
RENDER_VERSION = "1"  # bump when a renderer changes, so cached files and ETags move on
THUMB_WIDTH_PX = 256
# BGR: automatic boxes green, manual blue (the paper's Fig. 12).
AUTO_BGR = (60, 200, 60)
MANUAL_BGR = (255, 120, 40)
MEDIA_TYPES = {
    ".png": "image/png",
    ".jpg": "image/jpeg",
    ".jpeg": "image/jpeg",
    ".bmp": "image/bmp",
    ".tif": "image/tiff",
    ".tiff": "image/tiff",
}


@dataclass(frozen=True)
class ImageFile:
    path: Path
    etag: str
    media_type: str
    immutable: bool  # the bytes for this URL never change (frames); else revalidate (boxes, params)


def _write_atomic(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.{os.getpid()}.part")
    partial.write_bytes(data)
    os.replace(partial, path)


def _encode_png(image: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return data.tobytes()


def _cached(settings: Settings, key: str, ext: str, render: Callable[[], bytes]) -> tuple[Path, str]:
    etag = hashlib.sha256(f"{RENDER_VERSION}:{key}".encode()).hexdigest()[:32]
    path = settings.cache_dir / etag[:2] / f"{etag}{ext}"
    if not path.exists():
        _write_atomic(path, render())
    return path, etag


def _frames(session: Session, pair: Pair) -> tuple[Survey, SonarFrame, OpticalFrame]:
    survey = session.get(Survey, pair.survey_id)
    sonar = session.get(SonarFrame, pair.sonar_frame_id)
    optical = session.get(OpticalFrame, pair.optical_frame_id)
    assert survey is not None and sonar is not None and optical is not None
    return survey, sonar, optical


def _check_view(view: str) -> None:
    if view not in ("polar", "fan"):
        raise InputError(f"unknown view {view!r}; use polar or fan", field="view")


def sonar_image(*, session: Session, settings: Settings, pair_id: int, view: str) -> ImageFile:
    _check_view(view)
    pair = get_pair(session=session, pair_id=pair_id)
    survey, sonar, _ = _frames(session, pair)
    stored = ImageStore(settings.store_dir).path(sonar.sha256, sonar.ext)
    if view == "polar" and sonar.ext == ".png":
        return ImageFile(stored, sonar.sha256[:32], "image/png", True)
    geometry = survey_geometry(survey)

    def render() -> bytes:
        image = read_grey(stored)
        return _encode_png(polar_to_fan(image, geometry) if view == "fan" else image)

    path, etag = _cached(settings, f"sonar:{sonar.sha256}:{view}:{survey.id}", ".png", render)
    return ImageFile(path, etag, "image/png", True)


def optical_image(*, session: Session, settings: Settings, pair_id: int, undistort: bool) -> ImageFile:
    pair = get_pair(session=session, pair_id=pair_id)
    survey, _, optical = _frames(session, pair)
    stored = ImageStore(settings.store_dir).path(optical.sha256, optical.ext)
    if not undistort:
        return ImageFile(
            stored, optical.sha256[:32], MEDIA_TYPES.get(optical.ext, "application/octet-stream"), True
        )
    camera = CameraModel.from_json(survey.camera)

    def render() -> bytes:
        image = cv2.imread(str(stored), cv2.IMREAD_COLOR)
        if image is None:
            raise InputError("the stored optical frame cannot be read; the data directory may be damaged")
        ok, data = cv2.imencode(".jpg", camera.undistort_image(image), [cv2.IMWRITE_JPEG_QUALITY, 92])
        return data.tobytes()

    camera_key = hashlib.sha256(repr(sorted(survey.camera.items())).encode()).hexdigest()[:16]
    path, etag = _cached(settings, f"undistort:{optical.sha256}:{camera_key}", ".jpg", render)
    return ImageFile(path, etag, "image/jpeg", True)


def stage_image(
    *,
    session: Session,
    settings: Settings,
    pair_id: int,
    stage: str,
    view: str,
    preset_name: str | None = None,
) -> ImageFile:
    """One preprocessing stage, with the parameters of the pair's automatic boxes unless a preset is named."""
    _check_view(view)
    if stage not in STAGES:
        raise InputError(f"unknown stage {stage!r}; use one of {', '.join(STAGES)}", field="stage")
    pair = get_pair(session=session, pair_id=pair_id)
    survey, sonar, _ = _frames(session, pair)
    if preset_name is None:
        preset_used, params = pair_params(session=session, pair_id=pair_id)
    else:
        preset_used, params = preset_name, resolve_params(preset_name)
    geometry = survey_geometry(survey)
    stored = ImageStore(settings.store_dir).path(sonar.sha256, sonar.ext)

    def render() -> bytes:
        stages = preprocess(read_grey(stored), geometry, params, full_diffusion=True)
        image = _display(getattr(stages, stage))
        return _encode_png(
            polar_to_fan(image, geometry, nearest=stage in ("binarised", "closed"))
            if view == "fan"
            else image
        )

    key = f"stage:{sonar.sha256}:{stage}:{view}:{survey.id}:{params_digest(preset_used, params)}"
    path, etag = _cached(settings, key, ".png", render)
    return ImageFile(path, etag, "image/png", preset_name is not None)


def _display(image: np.ndarray) -> np.ndarray:
    """A stage as 8-bit grey: masks (bool, 0/1) become 0/255, floats are clipped."""
    if image.dtype == bool:
        return image.astype(np.uint8) * 255
    if image.dtype != np.uint8:
        if image.size and float(image.max()) <= 1.0:
            return (np.clip(image, 0, 1) * 255).astype(np.uint8)
        return np.clip(image, 0, 255).astype(np.uint8)
    if image.size and int(image.max()) <= 1:
        return image * 255
    return image


def thumbnail(*, session: Session, settings: Settings, pair_id: int) -> ImageFile:
    """Fan view of the sonar frame, THUMB_WIDTH_PX wide, with automatic and manual box outlines."""
    pair = get_pair(session=session, pair_id=pair_id)
    survey, sonar, _ = _frames(session, pair)
    boxes = session.execute(
        select(col(Box.source), col(Box.x0), col(Box.y0), col(Box.x1), col(Box.y1))
        .where(
            col(Box.pair_id) == pair_id,
            col(Box.modality) == Modality.sonar,
            col(Box.source).in_([BoxSource.auto, BoxSource.manual]),
        )
        .order_by(col(Box.id))
    ).all()
    geometry = survey_geometry(survey)
    stored = ImageStore(settings.store_dir).path(sonar.sha256, sonar.ext)

    def render() -> bytes:
        fan = polar_to_fan(read_grey(stored), geometry)
        scale = THUMB_WIDTH_PX / fan.shape[1]
        small: np.ndarray = cv2.resize(
            fan, (THUMB_WIDTH_PX, max(1, round(fan.shape[0] * scale))), interpolation=cv2.INTER_AREA
        )
        # Sonar frames are mostly dark speckle: stretch so the returns show at thumbnail size.
        bright = float(np.percentile(small, 99.5))
        if bright > 0:
            small = cv2.convertScaleAbs(small, alpha=min(8.0, 255.0 / bright))
        canvas = cv2.cvtColor(small, cv2.COLOR_GRAY2BGR)
        for source, x0, y0, x1, y1 in boxes:
            u0, v0, u1, v1 = polar_box_to_fan((x0, y0, x1, y1), geometry)
            colour = AUTO_BGR if source == BoxSource.auto else MANUAL_BGR
            cv2.rectangle(
                canvas,
                (int(u0 * scale), int(v0 * scale)),
                (int(np.ceil(u1 * scale)), int(np.ceil(v1 * scale))),
                colour,
                1,
            )
        return _encode_png(canvas)

    box_key = hashlib.sha256(repr(boxes).encode()).hexdigest()[:16]
    path, etag = _cached(settings, f"thumb2:{sonar.sha256}:{survey.id}:{box_key}", ".png", render)
    return ImageFile(path, etag, "image/png", False)
