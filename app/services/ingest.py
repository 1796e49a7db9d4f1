"""Ingest of a survey bundle: validate everything, store the images, create the survey in one transaction."""

from __future__ import annotations

import logging
import math
import shutil
import struct
import tempfile
import uuid
import zlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from hashlib import sha256
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from sqlalchemy import insert
from sqlmodel import Session, col

from app.config import Settings
from app.core.boxes import Box as CoreBox
from app.core.bundle import Bundle, FrameRecord, load_bundle, pair_bundle, safe_extract_zip
from app.core.errors import InputError, ProblemList
from app.core.imagesize import header_problem
from app.image_store import ImageStore
from app.models import (
    BoxSource,
    LabelClass,
    Modality,
    OpticalFrame,
    Pair,
    SonarFrame,
    Survey,
    utcnow,
)
from app.services.boxes import box_row, insert_boxes

log = logging.getLogger("knots.ingest")


@dataclass(frozen=True)
class StoredImage:
    sha256: str
    ext: str
    width: int
    height: int
    size_bytes: int


def _hash_and_decode(path: Path, rel: str, shape: tuple[int, int], grey: bool) -> StoredImage | str:
    """Hash the bytes and decode them once, so a truncated file is caught before anything is stored."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        return f"cannot read the file ({exc.strerror})"
    digest = sha256(data).hexdigest()
    # The header first: a frame claiming gigapixels must be refused before it is decoded.
    refused = header_problem(data, shape)
    if refused:
        return refused
    if data[:3] == b"\xff\xd8\xff":
        # JPEG: decoding at 1/8 scale still entropy-decodes the whole stream, at a fraction of the cost;
        # the header check above has already matched its size.
        if data.rstrip(b"\0")[-2:] != b"\xff\xd9":
            return "truncated JPEG (no end-of-image marker); export it again"
        if cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_REDUCED_GRAYSCALE_8) is None:
            return "cannot decode the image (truncated or not an image); export it again"
        return StoredImage(digest, path.suffix.lower(), shape[1], shape[0], len(data))
    if data[:8] == PNG_SIGNATURE:
        # PNG: the chunk structure and CRCs, then the pixel stream inflated to its end (zlib checks
        # its Adler-32) at the length the header implies: what a decode would catch, at a fraction
        # of its cost (no unfiltering, no image in memory); the header check has matched the size.
        return _png_problem(data) or StoredImage(digest, path.suffix.lower(), shape[1], shape[0], len(data))
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED) if data else None
    if image is None:
        return "cannot decode the image (truncated or not an image); export it again"
    if image.dtype != np.uint8:
        return f"pixels are {image.dtype}, not 8-bit; convert the frame to 8-bit"
    if image.shape[:2] != shape:
        what = "the survey's sonar frames" if grey else "camera.json"
        return f"image is {image.shape[1]}x{image.shape[0]}, but {what} say {shape[1]}x{shape[0]}"
    return StoredImage(digest, path.suffix.lower(), image.shape[1], image.shape[0], len(data))


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _png_problem(data: bytes) -> str | None:
    """Why a PNG is damaged (truncated, a chunk CRC wrong, no pixels, not 8-bit), or None."""
    pos, first = 8, True
    idat: list[bytes] = []
    while pos + 12 <= len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        end = pos + 12 + length
        if end > len(data):
            return "truncated PNG (a chunk runs past the end of the file); export it again"
        (crc,) = struct.unpack(">I", data[end - 4 : end])
        if zlib.crc32(data[pos + 4 : end - 4]) != crc:
            return f"damaged PNG (the {kind.decode('latin-1')} chunk at byte {pos} fails its CRC)"
        if first and (kind != b"IHDR" or length < 13):
            return "damaged PNG (no IHDR header first)"
        if first and data[pos + 16] != 8:
            return f"{data[pos + 16]}-bit pixels; frames must be 8-bit"
        first = False
        if kind == b"IDAT":
            idat.append(data[pos + 8 : end - 4])
        if kind == b"IEND":
            return _png_pixels_problem(data, idat) if idat else "PNG without pixel data (no IDAT chunk)"
        pos = end
    return "truncated PNG (no IEND chunk at the end); export it again"


_PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}  # colour type -> samples per pixel


def _png_pixels_problem(data: bytes, idat: list[bytes]) -> str | None:
    """Inflate the IDAT stream to its end, in bounded pieces; it must hold exactly the header's rows."""
    width, height = struct.unpack(">II", data[16:24])
    bit_depth, colour_type, interlace = data[24], data[25], data[28]
    channels = _PNG_CHANNELS.get(colour_type)
    if channels is None:
        return f"damaged PNG (unknown colour type {colour_type})"
    row_bytes = 1 + (width * channels * bit_depth + 7) // 8
    expected = height * row_bytes if interlace == 0 else None  # Adam7 rows differ per pass
    inflater = zlib.decompressobj()
    total = 0
    try:
        for piece in idat:
            while piece and (expected is None or total <= expected):
                total += len(inflater.decompress(piece, 1 << 20))  # at most 1 MiB out at a time
                piece = inflater.unconsumed_tail
        total += len(inflater.flush())
    except zlib.error:
        return "damaged PNG (the pixel data does not inflate); export it again"
    if not inflater.eof:
        return "truncated PNG (the pixel data ends early); export it again"
    if expected is not None and total != expected:
        return f"damaged PNG (pixel data holds {total} bytes, the {width}x{height} header needs {expected})"
    return None


def _check_images(bundle: Bundle, workers: int) -> tuple[list[StoredImage], list[StoredImage]]:
    """Decode and hash every frame in parallel threads (OpenCV and hashlib release the GIL)."""
    sonar_shape = bundle.sonar_shape
    optical_shape = (bundle.optical_size[1], bundle.optical_size[0])
    jobs: list[tuple[Path, str, tuple[int, int], bool]] = [
        (bundle.sonar_path(r), f"sonar/{r.file}", sonar_shape, True) for r in bundle.sonar_frames
    ] + [(bundle.optical_path(r), f"optical/{r.file}", optical_shape, False) for r in bundle.optical_frames]
    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        results = list(pool.map(lambda job: _hash_and_decode(*job), jobs))
    problems = ProblemList()
    for (_, rel, _, _), result in zip(jobs, results, strict=True):
        if isinstance(result, str):
            problems.add(result, file=rel)
    problems.raise_if_any()
    stored = [r for r in results if isinstance(r, StoredImage)]
    n_sonar = len(bundle.sonar_frames)
    return stored[:n_sonar], stored[n_sonar:]


def _labels(bundle: Bundle, folder_method: str, records: list[FrameRecord]) -> dict[int, list[CoreBox]]:
    problems = ProblemList()
    out: dict[int, list[CoreBox]] = {}
    reader = getattr(bundle, folder_method)
    for index, rec in enumerate(records):
        try:
            boxes = reader(rec)
        except InputError as exc:
            problems.problems.extend(exc.problems)
            continue
        if boxes:
            out[index] = boxes
    problems.raise_if_any()
    return out


def _calibrate(bundle: Bundle) -> dict[str, Any] | None:
    """Run the engine's checkerboard calibration when the bundle has calibration images."""
    if not bundle.calibration_images or bundle.board is None:
        return None
    try:
        from app.core import calibration
    except ImportError:
        log.warning("calibration images present, but this build has no calibration module")
        return None
    try:
        result = calibration.calibrate_folder(
            bundle.root / "calibration", bundle.board, bundle.calibration_images
        )
    except InputError as exc:
        # A failed calibration must not block the survey: camera.json still holds a model.
        return {"rms_px": None, "n_views": 0, "camera": None, "error": str(exc)}
    return {
        "rms_px": float(result.rms_px),
        "n_views": int(result.n_views),
        "camera": result.camera.to_json(),
        "rejected": list(result.rejected),
    }


def ingest_bundle(
    *,
    session: Session,
    settings: Settings,
    path: Path,
    name: str | None = None,
    max_gap_s: float | None = None,
) -> Survey:
    """Validate a bundle folder or .zip and create its survey; on any failure nothing is left behind."""
    settings.ensure_dirs()
    staging = Path(tempfile.mkdtemp(prefix="ingest-", dir=settings.staging_dir))
    store = ImageStore(settings.store_dir)
    added: list[Path] = []
    try:
        path = Path(path)
        if path.is_file():
            if path.suffix.lower() != ".zip":
                raise InputError("expected a bundle folder or a .zip archive", file=path.name)
            safe_extract_zip(
                path,
                staging / "bundle",
                max_total_bytes=settings.unzip_max_bytes,
                max_files=settings.unzip_max_files,
            )
            root = staging / "bundle"
        elif path.is_dir():
            root = path
        else:
            raise InputError("not found: give a bundle folder or a .zip", file=str(path))
        try:
            # No image pass here: _check_images reads and checks every frame once, in parallel.
            bundle = load_bundle(root, check_images=False)
        except InputError:
            # Report the images' problems together with the rest (slower, but only for a bad bundle).
            bundle = load_bundle(root, check_images=True)
        gap_limit_s = settings.max_gap_s if max_gap_s is None else max_gap_s
        if not math.isfinite(gap_limit_s) or gap_limit_s < 0:
            raise InputError("max_gap_s must be a non-negative number of seconds", field="max_gap_s")
        sonar_images, optical_images = _check_images(bundle, settings.workers)
        optical_labels = _labels(bundle, "optical_boxes", bundle.optical_frames)
        sonar_labels = _labels(bundle, "manual_sonar_boxes", bundle.sonar_frames)
        calibration = _calibrate(bundle)
        pairing = pair_bundle(bundle, gap_limit_s)

        for rel_dir, records, images in (
            ("sonar", bundle.sonar_frames, sonar_images),
            ("optical", bundle.optical_frames, optical_images),
        ):
            for rec, image in zip(records, images, strict=True):
                digest, new = store.put(bundle.root / rel_dir / rec.file, sha256=image.sha256)
                if new:
                    added.append(store.path(digest, image.ext))
        survey = _write_survey(
            session=session,
            bundle=bundle,
            name=name or bundle.name,
            max_gap_s=gap_limit_s,
            sonar_images=sonar_images,
            optical_images=optical_images,
            pairing=pairing,
            optical_labels=optical_labels,
            sonar_labels=sonar_labels,
            calibration=calibration,
            source_name=path.name,
        )
        return survey
    except BaseException:
        session.rollback()
        for stored in added:
            stored.unlink(missing_ok=True)
        raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _write_survey(
    *,
    session: Session,
    bundle: Bundle,
    name: str,
    max_gap_s: float,
    sonar_images: list[StoredImage],
    optical_images: list[StoredImage],
    pairing: Any,
    optical_labels: dict[int, list[CoreBox]],
    sonar_labels: dict[int, list[CoreBox]],
    calibration: dict[str, Any] | None,
    source_name: str,
) -> Survey:
    """One transaction: the survey is invisible until everything is written."""
    geometry = bundle.geometry()
    rows, cols = bundle.sonar_shape
    optical_w, optical_h = bundle.optical_size
    mean_gap = float(pairing.mean_gap_s) if math.isfinite(pairing.mean_gap_s) else None
    survey = Survey(
        name=name,
        max_gap_s=max_gap_s,
        sonar=bundle.sonar.to_json() | {"n_ranges": rows},
        camera=bundle.camera.to_json(),
        calibration=calibration,
        sensor=dict(getattr(bundle, "sensor", None) or {}),
        class_sizes_m=dict(bundle.class_sizes_m) or None,
        sonar_width=cols,
        sonar_height=rows,
        optical_width=optical_w,
        optical_height=optical_h,
        mean_gap_s=mean_gap,
        n_unpaired_sonar=int(pairing.n_unpaired),
        source_name=source_name,
    )
    session.add(survey)
    session.flush()
    survey_id = survey.id
    session.execute(
        insert(LabelClass),
        [{"survey_id": survey_id, "position": i, "name": c} for i, c in enumerate(bundle.classes)],
    )

    def frame_rows(records: list[FrameRecord], images: list[StoredImage]) -> list[dict[str, Any]]:
        return [
            {
                "survey_id": survey_id,
                "position": i,
                "file": rec.file,
                "sha256": img.sha256,
                "ext": img.ext,
                "timestamp_s": rec.timestamp_s,
                "width": img.width,
                "height": img.height,
                "size_bytes": img.size_bytes,
            }
            for i, (rec, img) in enumerate(zip(records, images, strict=True))
        ]

    sonar_ids = list(
        session.execute(
            insert(SonarFrame).returning(col(SonarFrame.id), sort_by_parameter_order=True),
            frame_rows(bundle.sonar_frames, sonar_images),
        ).scalars()
    )
    optical_ids = list(
        session.execute(
            insert(OpticalFrame).returning(col(OpticalFrame.id), sort_by_parameter_order=True),
            frame_rows(bundle.optical_frames, optical_images),
        ).scalars()
    )

    paired = [i for i in range(len(bundle.sonar_frames)) if pairing.optical_index[i] >= 0]
    paired.sort(key=lambda i: (bundle.sonar_frames[i].timestamp_s, i))
    now = utcnow()
    pair_rows = []
    for index, sonar_index in enumerate(paired):
        pair_rows.append(
            {
                "survey_id": survey_id,
                "index": index,
                "sonar_frame_id": sonar_ids[sonar_index],
                "optical_frame_id": optical_ids[int(pairing.optical_index[sonar_index])],
                "timestamp_s": bundle.sonar_frames[sonar_index].timestamp_s,
                "gap_s": float(pairing.gap_s[sonar_index]),
                "status": "unreviewed",
                "no_object": False,
                "version": 1,
            }
        )
    pair_ids = (
        list(
            session.execute(
                insert(Pair).returning(col(Pair.id), sort_by_parameter_order=True), pair_rows
            ).scalars()
        )
        if pair_rows
        else []
    )

    box_rows: list[dict[str, Any]] = []
    for pair_id, sonar_index in zip(pair_ids, paired, strict=True):
        common = {"pair_id": pair_id, "survey_id": survey_id, "geometry": geometry, "now": now}
        box_rows.extend(
            box_row(modality=Modality.optical, source=BoxSource.imported, box=box, **common)
            for box in optical_labels.get(int(pairing.optical_index[sonar_index]), [])
        )
        box_rows.extend(
            box_row(modality=Modality.sonar, source=BoxSource.manual, box=box, **common)
            for box in sonar_labels.get(sonar_index, [])
        )
    # The bundle's labels carry no audit trail; the pairs' statistics follow their manual boxes.
    insert_boxes(session=session, rows=box_rows)
    session.commit()
    session.refresh(survey)
    return survey


def staging_upload_path(settings: Settings) -> Path:
    settings.ensure_dirs()
    return settings.staging_dir / f"upload-{uuid.uuid4().hex}.zip"
