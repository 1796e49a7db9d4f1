"""Evaluation job: a registered model over a survey's sonar frames, scored against auto or manual boxes.

Each chunk runs the model on its pairs' sonar frames (polar, or rendered fan frames), stores the
detections at or above `store_conf` as `prediction` boxes (replacing earlier predictions of those
pairs, so the review page shows the latest model's), and keeps every detection at or above `conf`
(default 0.001, as Ultralytics validates) in a part file. `finish` scores them with
`detection_metrics`: precision, recall and mAP50 per class and for all (the paper's Tables II-V).
"""

from __future__ import annotations

import json
import os
import shutil
from functools import lru_cache
from pathlib import Path
from typing import Any

import cv2
from sqlalchemy import func, select
from sqlmodel import Session, col

from app.core.boxes import Box as CoreBox
from app.core.errors import InputError
from app.core.geometry import fan_box_to_polar, polar_box_to_fan, polar_to_fan
from app.core.metrics import detection_metrics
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
from app.jobs.tasks.schemas import EvaluateParams, filters_dict, parse_params
from app.models import Box, BoxSource, DetectionModel, Job, Modality, Survey, utcnow
from app.services.boxes import box_row, replace_boxes
from app.services.errors import NotFoundError
from app.services.exchange import export_items, pair_rows, select_pairs
from app.services.pairs import PairFilters, filtered_pair_ids
from app.services.surveys import survey_classes, survey_geometry

PARAM_KEYS = {"model_id", "against", "view", "conf", "store_conf", "imgsz", "filters", "chunk_pairs"}


@lru_cache(maxsize=2)
def _detector(path: str, classes: tuple[str, ...], mapping: tuple[tuple[str, str], ...]) -> Any:
    from app.ml.yolo import load_detector

    return load_detector(Path(path), list(classes), dict(mapping) or None)


def _parts_dir(data_dir: Path, job_id: int) -> Path:
    return Path(data_dir) / "evaluations" / f"job_{job_id}"


class EvaluateTask:
    def validate(self, *, session: Session, survey_id: int | None, params: dict[str, Any]) -> dict[str, Any]:
        check_survey_and_params(
            session=session, survey_id=survey_id, params=params, allowed=PARAM_KEYS, job_name="an evaluation"
        )
        p = parse_params(EvaluateParams, params)
        if session.get(DetectionModel, p.model_id) is None:
            raise InputError(
                "'model_id' must name a registered model (POST /api/models or a train job)", field="model_id"
            )
        filters = filters_dict(p.filters)
        PairFilters.from_dict(filters)
        return p.model_dump(exclude_none=True, exclude={"filters"}) | {"filters": filters}

    def plan(self, *, session: Session, job: Job) -> list[int]:
        from app.config import get_settings

        assert job.survey_id is not None
        ids = filtered_pair_ids(
            session=session, survey_id=job.survey_id, filters=PairFilters.from_dict(job.params.get("filters"))
        )
        rows = select_pairs(
            pair_rows(
                session=session,
                store=ImageStore(get_settings().store_dir),
                survey_id=job.survey_id,
                pair_ids=ids,
            ),
            job.params["against"],
        )
        if not rows:
            raise InputError(
                f"no pairs with {job.params['against']} boxes to evaluate against", field="against"
            )
        return [r.pair_id for r in rows]

    def prepare(self, *, session: Session, job: Job) -> dict[str, Any]:
        model = session.get(DetectionModel, job.params["model_id"])
        survey = session.get(Survey, job.survey_id)
        if model is None or survey is None:
            raise NotFoundError("the job's model or survey was deleted")
        assert survey.id is not None
        return {
            "survey_id": survey.id,
            "model_path": model.path,
            "mapping": model.mapping,
            "classes": survey_classes(session=session, survey_id=survey.id),
        }

    def run_chunk(self, spec: ChunkSpec) -> None:
        ctx = spec.context
        data_dir = Path(spec.data_dir)
        store = ImageStore(data_dir / "store")
        model_path = Path(ctx["model_path"])
        if not model_path.is_absolute():
            model_path = data_dir / "models" / model_path
        detector = _detector(str(model_path), tuple(ctx["classes"]), tuple(sorted(ctx["mapping"].items())))
        with Session(engine_for(spec.db_url)) as session:
            if not chunk_may_run(session, spec.job_id):
                raise ChunkSkipped("job no longer running")
            job = session.get(Job, spec.job_id)
            survey = session.get(Survey, ctx["survey_id"])
            assert job is not None and survey is not None
            p = dict(job.params)
            rows = pair_rows(session=session, store=store, survey_id=survey.id, pair_ids=spec.item_ids)  # type: ignore[arg-type]
            items = export_items(session=session, survey=survey, rows=rows, choice=p["against"])
            geometry = survey_geometry(survey)
        images = []
        for it in items:
            image = cv2.imread(str(it.image_path), cv2.IMREAD_GRAYSCALE)
            if image is None:
                raise InputError(f"stored sonar frame {it.image_path.name} cannot be read")
            images.append(polar_to_fan(image, geometry) if p["view"] == "fan" else image)
        predictions = detector.predict(images, conf=p["conf"], imgsz=p.get("imgsz")) if images else []
        part = {
            str(r.pair_id): [[*b.xyxy, b.label, b.score] for b in boxes]
            for r, boxes in zip(rows, predictions, strict=True)
        }
        parts = _parts_dir(data_dir, spec.job_id)
        parts.mkdir(parents=True, exist_ok=True)
        tmp = parts / f"{spec.chunk:06d}.partial"
        tmp.write_text(json.dumps(part))
        os.replace(tmp, parts / f"{spec.chunk:06d}.json")
        now = utcnow()
        stored = []
        for r, boxes in zip(rows, predictions, strict=True):
            for b in boxes:
                if b.score is not None and b.score < p["store_conf"]:
                    continue
                xyxy = fan_box_to_polar(b.xyxy, geometry) if p["view"] == "fan" else b.xyxy
                if xyxy[2] <= xyxy[0] or xyxy[3] <= xyxy[1]:
                    continue
                stored.append(
                    box_row(
                        pair_id=r.pair_id,
                        survey_id=ctx["survey_id"],
                        modality=Modality.sonar,
                        source=BoxSource.prediction,
                        box=CoreBox(xyxy[0], xyxy[1], xyxy[2], xyxy[3], b.label, b.score),
                        geometry=geometry,
                        job_id=spec.job_id,
                        now=now,
                    )
                )
        with Session(engine_for(spec.db_url, immediate=True)) as session:
            claim_chunk(session, spec)
            replace_boxes(session=session, pair_ids=spec.item_ids, source=BoxSource.prediction, rows=stored)
            record_progress(session, spec.job_id, len(spec.item_ids))
            session.commit()

    def finish(self, *, session: Session, job: Job) -> dict[str, Any]:
        from app.config import get_settings

        survey = session.get(Survey, job.survey_id)
        if survey is None:
            raise NotFoundError("the survey was deleted")
        parts = _parts_dir(get_settings().data_dir, job.id)  # type: ignore[arg-type]
        predictions: dict[int, list[CoreBox]] = {}
        for f in sorted(parts.glob("*.json")):
            for pid, boxes in json.loads(f.read_text()).items():
                predictions[int(pid)] = [
                    CoreBox(x0, y0, x1, y1, label, score) for x0, y0, x1, y1, label, score in boxes
                ]
        shutil.rmtree(parts, ignore_errors=True)
        classes = survey_classes(session=session, survey_id=survey.id)  # type: ignore[arg-type]
        rows = pair_rows(
            session=session,
            store=ImageStore(get_settings().store_dir),
            survey_id=survey.id,  # type: ignore[arg-type]
            pair_ids=job.plan,
        )
        items = export_items(session=session, survey=survey, rows=rows, choice=job.params["against"])
        geometry = survey_geometry(survey)
        refs = []
        for it in items:
            boxes = it.boxes
            if job.params["view"] == "fan":
                boxes = [CoreBox(*polar_box_to_fan(b.xyxy, geometry), b.label) for b in boxes]
            refs.append(boxes)
        table = detection_metrics([predictions.get(r.pair_id, []) for r in rows], refs, classes)
        return {
            "metrics": table,
            "model_id": job.params["model_id"],
            "against": job.params["against"],
            "view": job.params["view"],
            "pairs": len(rows),
            "predictions_stored": int(
                session.execute(
                    select(func.count())
                    .select_from(Box)
                    .where(col(Box.job_id) == job.id, col(Box.source) == BoxSource.prediction)
                ).scalar()
                or 0
            ),
        }


TASK = EvaluateTask()
