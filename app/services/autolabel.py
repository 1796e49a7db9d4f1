"""The transfer of one pair's optical boxes into automatic sonar boxes, and writing them back.

Shared by the auto-label job's chunks and by the retransfer of a single pair. Functions here take
ids, rows and arrays only, so a chunk can run in any process that can open the database.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from sqlalchemy import delete, exists, insert, select
from sqlalchemy.exc import IntegrityError
from sqlmodel import Session, col

from app.core import boxes as core_boxes
from app.core.errors import InputError
from app.core.geometry import SonarGeometry
from app.core.optics import CameraModel
from app.core.params import TransferParams, preset
from app.image_store import ImageStore
from app.models import Box, BoxSource, Modality, ParamSet, TransferOutcome, utcnow
from app.services.boxes import box_row, replace_boxes, to_core

OpticalChoice = Literal["auto", "imported", "optical_detection"]


@dataclass
class PairTransfer:
    """What the transfer made of one pair: new automatic boxes and one outcome per optical box."""

    pair_id: int
    boxes: list[dict[str, Any]] = field(default_factory=list)
    outcomes: list[dict[str, Any]] = field(default_factory=list)


def resolve_params(
    preset_name: str = "default",
    overrides: dict[str, Any] | None = None,
    *,
    class_sizes_m: dict[str, float] | None = None,
) -> TransferParams:
    """A preset with overrides, and the survey's class sizes (survey.json ``class_sizes_m``) for the
    classes the overrides give no size; unknown names or bad values raise InputError naming the field."""
    if preset_name not in ("paper", "default"):
        raise InputError(f"unknown preset {preset_name!r}; use 'paper' or 'default'", field="preset")
    base = preset(preset_name)
    if overrides and not isinstance(overrides, dict):
        raise InputError("'params' must be an object of parameter names to values", field="params")
    params = TransferParams.from_dict({**base.to_dict(), **overrides}, base=base) if overrides else base
    return params.with_class_sizes(class_sizes_m or {})


def params_digest(preset_name: str, params: TransferParams) -> str:
    text = json.dumps({"preset": preset_name, "params": params.to_dict()}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def param_set_id(*, session: Session, preset_name: str, params: TransferParams) -> int:
    """Id of the stored parameter set (created on first use); commits if it creates one."""
    digest = params_digest(preset_name, params)
    found = session.execute(select(col(ParamSet.id)).where(col(ParamSet.digest) == digest)).scalar()
    if found is not None:
        return int(found)
    try:
        row = ParamSet(digest=digest, preset=preset_name, params=params.to_dict())
        session.add(row)
        session.commit()
        return int(row.id)  # type: ignore[arg-type]
    except IntegrityError:
        session.rollback()
        return int(
            session.execute(select(col(ParamSet.id)).where(col(ParamSet.digest) == digest)).scalar_one()
        )


def optical_sources(*, session: Session, survey_id: int, choice: OpticalChoice = "auto") -> list[BoxSource]:
    """The optical boxes the transfer starts from: reviewer-drawn ones always, plus detections or imports.

    `auto` takes the optical detection job's boxes when the survey has any, else the imported labels.
    """
    if choice == "auto":
        has_detections = session.execute(
            select(
                exists().where(
                    col(Box.survey_id) == survey_id,
                    col(Box.modality) == Modality.optical,
                    col(Box.source) == BoxSource.optical_detection,
                )
            )
        ).scalar()
        choice = "optical_detection" if has_detections else "imported"
    if choice not in ("imported", "optical_detection"):
        raise InputError(
            f"unknown optical source {choice!r}; use auto, imported or optical_detection",
            field="optical_source",
        )
    return [BoxSource.manual, BoxSource(choice)]


def optical_boxes_by_pair(
    *, session: Session, pair_ids: list[int], sources: list[BoxSource]
) -> dict[int, list[Box]]:
    out: dict[int, list[Box]] = {pid: [] for pid in pair_ids}
    rows = (
        session.execute(
            select(Box)
            .where(
                col(Box.pair_id).in_(pair_ids),
                col(Box.modality) == Modality.optical,
                col(Box.source).in_(sources),
            )
            .order_by(col(Box.pair_id), col(Box.id))
        )
        .scalars()
        .all()
    )
    for box in rows:
        out[box.pair_id].append(box)
    return out


def read_grey(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError(
            "the stored sonar frame cannot be read; the data directory may be damaged", file=str(path)
        )
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    return image


def compute_transfer(
    *,
    pair_id: int,
    sonar_image: np.ndarray,
    geometry: SonarGeometry,
    camera: CameraModel,
    optical: list[Box],
    params: TransferParams,
) -> PairTransfer:
    """Run the engine's transfer and express its result as rows to write."""
    from app.core.transfer import transfer

    out = PairTransfer(pair_id)
    if not optical:
        return out
    result = transfer(sonar_image, geometry, [to_core(b) for b in optical], camera, params)
    height, width = sonar_image.shape[:2]

    def band(optical_index: int, reason: str | None, box_index: int | None) -> dict[str, Any]:
        col0, col1 = (float(v) for v in result.bands[optical_index])
        return {
            "optical_box_id": optical[optical_index].id,
            "label": optical[optical_index].label,
            "col0": col0,
            "col1": col1,
            "bearing_deg0": float(geometry.bearing_deg_at(min(max(col0, 0.0), width))),
            "bearing_deg1": float(geometry.bearing_deg_at(min(max(col1, 0.0), width))),
            "reason": reason,
            "box_index": box_index,
        }

    for detection in result.boxes:
        box = detection.box
        x0, y0, x1, y1 = core_boxes.Box(
            max(0.0, box.x0),
            max(0.0, box.y0),
            min(float(width), box.x1),
            min(float(height), box.y1),
            box.label,
        ).xyxy
        index = detection.optical_index
        out.boxes.append(
            {
                "label": box.label,
                "x0": x0,
                "y0": y0,
                "x1": x1,
                "y1": y1,
                "score": box.score,
                "confidence": detection.confidence,
                "optical_box_id": optical[index].id if index is not None else None,
            }
        )
        if index is not None:
            out.outcomes.append(band(index, None, len(out.boxes) - 1))
    for miss in result.misses:
        out.outcomes.append(band(miss.optical_index, miss.reason, None))
    return out


def write_transfer(
    *,
    session: Session,
    survey_id: int,
    geometry: SonarGeometry,
    result: PairTransfer,
    job_id: int | None,
    param_set: int | None,
) -> int:
    """Replace the pair's automatic boxes with `result` (same transaction; manual boxes untouched)."""
    return write_transfers(
        session=session,
        survey_id=survey_id,
        geometry=geometry,
        results=[result],
        job_id=job_id,
        param_set=param_set,
    )


def write_transfers(
    *,
    session: Session,
    survey_id: int,
    geometry: SonarGeometry,
    results: list[PairTransfer],
    job_id: int | None,
    param_set: int | None,
) -> int:
    """Replace the automatic boxes of a chunk of pairs, in a handful of batched statements."""
    if not results:
        return 0
    pair_ids = [r.pair_id for r in results]
    session.execute(delete(TransferOutcome).where(col(TransferOutcome.pair_id).in_(pair_ids)))
    now = utcnow()
    rows = [
        box_row(
            pair_id=result.pair_id,
            survey_id=survey_id,
            modality=Modality.sonar,
            source=BoxSource.auto,
            box=core_boxes.Box(box["x0"], box["y0"], box["x1"], box["y1"], box["label"], box["score"]),
            geometry=geometry,
            job_id=job_id,
            param_set_id=param_set,
            optical_box_id=box["optical_box_id"],
            confidence=box["confidence"],
            now=now,
        )
        for result in results
        for box in result.boxes
    ]
    box_ids = replace_boxes(session=session, pair_ids=pair_ids, source=BoxSource.auto, rows=rows)
    outcome_rows = []
    first = 0  # index in box_ids of the current pair's first new box
    for result in results:
        for outcome in result.outcomes:
            values = dict(outcome)
            box_index = values.pop("box_index")
            values["sonar_box_id"] = box_ids[first + box_index] if box_index is not None else None
            outcome_rows.append(
                {"pair_id": result.pair_id, "job_id": job_id, "param_set_id": param_set, **values}
            )
        first += len(result.boxes)
    if outcome_rows:
        session.execute(insert(TransferOutcome), outcome_rows)
    return len(box_ids)


def pair_params(*, session: Session, pair_id: int) -> tuple[str, TransferParams]:
    """The preset and parameters that made the pair's current automatic boxes (else the default preset)."""
    set_id = session.execute(
        select(col(TransferOutcome.param_set_id))
        .where(col(TransferOutcome.pair_id) == pair_id)
        .order_by(col(TransferOutcome.id).desc())
        .limit(1)
    ).scalar()
    if set_id is None:
        set_id = session.execute(
            select(col(Box.param_set_id))
            .where(col(Box.pair_id) == pair_id, col(Box.source) == BoxSource.auto)
            .order_by(col(Box.id).desc())
            .limit(1)
        ).scalar()
    row = session.get(ParamSet, set_id) if set_id is not None else None
    if row is None:
        return "default", preset("default")
    return row.preset, TransferParams.from_dict(row.params, base=preset(row.preset))


def retransfer_if_optical(*, session: Session, store: ImageStore, box: Box) -> dict[str, Any] | None:
    """After a reviewer changed `box`: if it is an optical box, re-run its pair's transfer and answer
    the new PairDetail (what the review page redraws), else None."""
    if box.modality != Modality.optical:
        return None
    from app.services.pairs import pair_detail

    retransfer_pair(session=session, store=store, pair_id=box.pair_id)
    return pair_detail(session=session, pair_id=box.pair_id)


def retransfer_pair(
    *,
    session: Session,
    store: ImageStore,
    pair_id: int,
    preset_name: str | None = None,
    overrides: dict[str, Any] | None = None,
) -> int:
    """Re-run the transfer for one pair from its current optical boxes; returns the number of new boxes.

    Without a preset, the parameters that made the pair's current automatic boxes are used again.
    `session` must take the write lock up front (a BEGIN IMMEDIATE session).
    """
    from app.core.geometry import SonarSpec
    from app.models import Pair, SonarFrame, Survey

    pair = session.get(Pair, pair_id)
    if pair is None:
        from app.services.errors import NotFoundError

        raise NotFoundError(f"pair {pair_id} not found")
    survey = session.get(Survey, pair.survey_id)
    sonar = session.get(SonarFrame, pair.sonar_frame_id)
    assert survey is not None and sonar is not None and survey.id is not None
    if preset_name is None and not overrides:
        preset_name, params = pair_params(session=session, pair_id=pair_id)
    else:
        preset_name = preset_name or "default"
        params = resolve_params(preset_name, overrides, class_sizes_m=survey.class_sizes_m)
    set_id = param_set_id(session=session, preset_name=preset_name, params=params)
    sources = optical_sources(session=session, survey_id=survey.id)
    optical = optical_boxes_by_pair(session=session, pair_ids=[pair_id], sources=sources)[pair_id]
    geometry = SonarSpec.from_json(survey.sonar).geometry(survey.sonar_height)
    result = compute_transfer(
        pair_id=pair_id,
        sonar_image=read_grey(store.path(sonar.sha256, sonar.ext)),
        geometry=geometry,
        camera=CameraModel.from_json(survey.camera),
        optical=optical,
        params=params,
    )
    count = write_transfer(
        session=session,
        survey_id=survey.id,
        geometry=geometry,
        result=result,
        job_id=None,
        param_set=set_id,
    )
    session.commit()
    return count
