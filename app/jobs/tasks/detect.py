"""Optical detection job: a registered YOLO model over paired optical frames -> `optical_detection` boxes."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from sqlalchemy import func, select
from sqlmodel import Session, col

from app.core.boxes import Box as CoreBox
from app.core.errors import InputError
from app.core.optics import CameraModel
from app.db import engine_for
from app.image_store import ImageStore
from app.jobs.base import (
    ChunkSkipped,
    ChunkSpec,
    check_survey_and_params,
    chunk_may_run,
    claim_chunk,
    record_progress,
)
from app.jobs.tasks.schemas import DetectParams, filters_dict, parse_params
from app.models import Box, BoxSource, DetectionModel, Job, Modality, OpticalFrame, Pair, Survey, utcnow
from app.services.boxes import box_row, replace_boxes
from app.services.errors import NotFoundError
from app.services.pairs import PairFilters, filtered_pair_ids
from app.services.surveys import survey_classes

PARAM_KEYS = {"model_id", "conf", "undistort", "filters", "chunk_pairs"}


@lru_cache(maxsize=2)
def _detector(path: str, classes: tuple[str, ...], mapping: tuple[tuple[str, str], ...]) -> Any:
    from app.ml.yolo import load_detector

    return load_detector(Path(path), list(classes), dict(mapping) or None)


def _redistort(box: Any, camera: CameraModel) -> tuple[float, float, float, float]:
    """An undistorted-frame box back into raw-frame pixels (boxes are stored on the raw frame)."""
    x0, y0, x1, y1 = box.xyxy
    t = np.linspace(0.0, 1.0, 9)
    xs = np.concatenate([x0 + (x1 - x0) * t, np.full(9, x1), x0 + (x1 - x0) * t, np.full(9, x0)])
    ys = np.concatenate([np.full(9, y0), y0 + (y1 - y0) * t, np.full(9, y1), y0 + (y1 - y0) * t])
    raw = camera.distort_points(np.stack([xs, ys], axis=1))
    return (
        max(0.0, float(raw[:, 0].min())),
        max(0.0, float(raw[:, 1].min())),
        min(float(camera.width), float(raw[:, 0].max())),
        min(float(camera.height), float(raw[:, 1].max())),
    )


class DetectTask:
    def validate(self, *, session: Session, survey_id: int | None, params: dict[str, Any]) -> dict[str, Any]:
        check_survey_and_params(
            session=session,
            survey_id=survey_id,
            params=params,
            allowed=PARAM_KEYS,
            job_name="a detection job",
        )
        p = parse_params(DetectParams, params)
        if session.get(DetectionModel, p.model_id) is None:
            raise InputError("'model_id' must name a registered model (POST /api/models)", field="model_id")
        filters = filters_dict(p.filters)
        PairFilters.from_dict(filters)
        return p.model_dump(exclude_none=True, exclude={"filters"}) | {"filters": filters}

    def plan(self, *, session: Session, job: Job) -> list[int]:
        assert job.survey_id is not None
        return filtered_pair_ids(
            session=session, survey_id=job.survey_id, filters=PairFilters.from_dict(job.params.get("filters"))
        )

    def prepare(self, *, session: Session, job: Job) -> dict[str, Any]:
        model = session.get(DetectionModel, job.params["model_id"])
        survey = session.get(Survey, job.survey_id)
        if model is None or survey is None:
            raise NotFoundError("the job's model or survey was deleted")
        return {
            "survey_id": survey.id,
            "model_path": model.path,
            "classes": survey_classes(session=session, survey_id=survey.id),  # type: ignore[arg-type]
            "mapping": model.mapping,
            "camera": survey.camera,
            "conf": job.params.get("conf", 0.25),
            "undistort": job.params.get("undistort", False),
        }

    def run_chunk(self, spec: ChunkSpec) -> None:
        ctx = spec.context
        store = ImageStore(Path(spec.data_dir) / "store")
        model_path = Path(ctx["model_path"])
        if not model_path.is_absolute():
            model_path = Path(spec.data_dir) / "models" / model_path
        detector = _detector(str(model_path), tuple(ctx["classes"]), tuple(sorted(ctx["mapping"].items())))
        camera = CameraModel.from_json(ctx["camera"])
        with Session(engine_for(spec.db_url)) as session:
            if not chunk_may_run(session, spec.job_id):
                raise ChunkSkipped("job no longer running")
            frames = session.execute(
                select(col(Pair.id), col(OpticalFrame.sha256), col(OpticalFrame.ext))
                .join(OpticalFrame, col(OpticalFrame.id) == Pair.optical_frame_id)
                .where(col(Pair.id).in_(spec.item_ids))
                .order_by(col(Pair.index))
            ).all()
        images = []
        for _, sha, ext in frames:
            image = cv2.imread(str(store.path(sha, ext)), cv2.IMREAD_COLOR)
            if image is None:
                raise InputError(f"stored optical frame {sha}{ext} cannot be read")
            images.append(camera.undistort_image(image) if ctx["undistort"] else image)
        predictions = detector.predict(images, ctx["conf"]) if images else []
        now = utcnow()
        rows = []
        for (pair_id, _, _), boxes in zip(frames, predictions, strict=True):
            for box in boxes:
                x0, y0, x1, y1 = _redistort(box, camera) if ctx["undistort"] else box.xyxy
                if x1 <= x0 or y1 <= y0:
                    continue
                rows.append(
                    box_row(
                        pair_id=pair_id,
                        survey_id=ctx["survey_id"],
                        modality=Modality.optical,
                        source=BoxSource.optical_detection,
                        box=CoreBox(x0, y0, x1, y1, box.label, box.score),
                        job_id=spec.job_id,
                        now=now,
                    )
                )
        with Session(engine_for(spec.db_url, immediate=True)) as session:
            claim_chunk(session, spec)
            pair_ids = [f[0] for f in frames]
            replace_boxes(session=session, pair_ids=pair_ids, source=BoxSource.optical_detection, rows=rows)
            record_progress(session, spec.job_id, len(spec.item_ids))
            session.commit()

    def finish(self, *, session: Session, job: Job) -> dict[str, Any]:
        n_boxes = session.execute(
            select(func.count())
            .select_from(Box)
            .where(col(Box.job_id) == job.id, col(Box.source) == BoxSource.optical_detection)
        ).scalar()
        return {
            "pairs": job.total,
            "optical_boxes": int(n_boxes or 0),
            "model_id": job.params.get("model_id"),
        }


TASK = DetectTask()
