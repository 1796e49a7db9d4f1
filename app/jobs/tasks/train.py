"""Training job: export the survey as YOLO and train Ultralytics on it, one chunk per view (polar, fan).

Each view is one chunk: it exports the selected pairs (hard links, or rendered fan frames), trains
with per-epoch progress written to the job row (done/total count epochs; `result.progress` holds
the losses and metrics), honours cancel between epochs, and registers the best weights as a
model of the survey. With `views: ["polar", "fan"]` both are trained and compared in the result,
as the paper compared its polar and cartesian models; with `test_manual` the manually labelled
pairs are held out and each model is also scored on them (the paper's Tables III and V).
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path
from typing import Any

import cv2
from sqlalchemy import select, update
from sqlmodel import Session, col

from app.core.boxes import Box as CoreBox
from app.core.errors import InputError
from app.core.exchange import export_yolo
from app.core.geometry import polar_box_to_fan, polar_to_fan
from app.core.metrics import detection_metrics
from app.db import engine_for
from app.image_store import ImageStore, sha256_file
from app.jobs.base import ChunkSkipped, ChunkSpec, check_survey_and_params, chunk_may_run, claim_chunk
from app.jobs.tasks.schemas import TrainParams, filters_dict, parse_params
from app.ml import require_ml
from app.models import DetectionModel, Job, Survey
from app.services.errors import NotFoundError
from app.services.exchange import export_items, optical_export_items, pair_rows, select_pairs
from app.services.pairs import PairFilters, filtered_pair_ids
from app.services.surveys import survey_classes

PARAM_KEYS = {
    "boxes",
    "views",
    "model",
    "epochs",
    "patience",
    "imgsz",
    "batch",
    "device",
    "split",
    "seed",
    "group_gap_s",
    "test_manual",
    "filters",
    "name",
    "modality",
}
VIEWS = ("polar", "fan")


class TrainTask:
    def validate(self, *, session: Session, survey_id: int | None, params: dict[str, Any]) -> dict[str, Any]:
        check_survey_and_params(
            session=session, survey_id=survey_id, params=params, allowed=PARAM_KEYS, job_name="a training job"
        )
        require_ml()  # refused at once (the Train button shows what to install), not after an export
        p = parse_params(TrainParams, params)
        if p.modality == "optical" and p.views != ["polar"]:
            raise InputError("an optical model trains on the raw frames: leave 'views' out", field="views")
        filters = filters_dict(p.filters)
        PairFilters.from_dict(filters)
        return p.model_dump(exclude={"filters", "name"}) | {
            "filters": filters,
            "name": p.name or "",
            "chunk_pairs": 1,  # one view per chunk
        }

    def plan(self, *, session: Session, job: Job) -> list[int]:
        return list(range(len(job.params["views"])))

    def prepare(self, *, session: Session, job: Job) -> dict[str, Any]:
        survey = session.get(Survey, job.survey_id)
        if survey is None:
            raise NotFoundError("the survey was deleted")
        assert survey.id is not None
        ids = filtered_pair_ids(
            session=session, survey_id=survey.id, filters=PairFilters.from_dict(job.params.get("filters"))
        )
        return {"survey_id": survey.id, "pair_ids": ids, "survey_name": survey.name}

    def run_chunk(self, spec: ChunkSpec) -> None:
        from app.ml.yolo import load_detector, train

        ctx = spec.context
        data_dir = Path(spec.data_dir)
        store = ImageStore(data_dir / "store")
        engine = engine_for(spec.db_url)
        with Session(engine) as session:
            if not chunk_may_run(session, spec.job_id):
                raise ChunkSkipped("job no longer running")
            job = session.get(Job, spec.job_id)
            survey = session.get(Survey, ctx["survey_id"])
            assert job is not None and survey is not None
            p = dict(job.params)
            classes = survey_classes(session=session, survey_id=survey.id)  # type: ignore[arg-type]
            all_rows = pair_rows(session=session, store=store, survey_id=survey.id, pair_ids=ctx["pair_ids"])  # type: ignore[arg-type]
            rows = all_rows if p.get("modality") == "optical" else select_pairs(all_rows, p["boxes"])
            if p.get("modality", "sonar") == "optical":
                items = optical_export_items(session=session, survey=survey, rows=rows)
            else:
                items = export_items(
                    session=session, survey=survey, rows=rows, choice=p["boxes"], test_manual=p["test_manual"]
                )
        view = p["views"][spec.item_ids[0]]
        n_views = len(p["views"])
        work = data_dir / "training" / f"job_{spec.job_id}" / view
        shutil.rmtree(work, ignore_errors=True)  # a resumed chunk starts its view again
        report = export_yolo(
            items,
            work / "data",
            classes,
            split=p["split"],
            seed=p["seed"],
            group_gap_s=p["group_gap_s"],
            test_manual=p["test_manual"],
            view=view,
        )
        base = spec.item_ids[0] * p["epochs"]
        started = time.monotonic()

        def on_epoch(info: dict[str, Any]) -> bool:
            with Session(engine_for(spec.db_url, immediate=True)) as s:
                done = base + info["epoch"]
                rate = info["epoch"] / max(time.monotonic() - started, 1e-6)
                total = n_views * p["epochs"]
                current = s.execute(select(col(Job.result)).where(col(Job.id) == spec.job_id)).scalar() or {}
                s.execute(
                    update(Job)
                    .where(col(Job.id) == spec.job_id)
                    .values(
                        done=done,
                        total=total,
                        rate_per_s=rate,
                        eta_s=(total - done) / rate if rate > 0 else None,
                        result=dict(current) | {"progress": {"view": view, **info}},
                    )
                )
                s.commit()
                cancel = s.execute(
                    select(col(Job.cancel_requested)).where(col(Job.id) == spec.job_id)
                ).scalar()
            return not cancel

        result = train(
            work / "data" / "data.yaml",
            work / "run",
            model=p["model"],
            epochs=p["epochs"],
            patience=p["patience"],
            imgsz=p["imgsz"],
            batch=p["batch"],
            device=p["device"],
            seed=p["seed"],
            on_epoch=on_epoch,
        )
        if result.cancelled:
            shutil.rmtree(work, ignore_errors=True)
            raise ChunkSkipped("training cancelled")
        outcome: dict[str, Any] = {
            "view": view,
            "val": result.metrics,
            "epochs_run": result.epochs_run,
            "splits": report.splits,
            "history": result.history,
        }
        test = [it for it in items if it.is_manual] if p["test_manual"] else []
        if test:
            detector = load_detector(result.best_weights, classes, device=p["device"])
            images, refs = [], []
            for it in test:
                flags = cv2.IMREAD_GRAYSCALE if it.geometry is not None else cv2.IMREAD_COLOR
                image = cv2.imread(str(it.image_path), flags)
                if image is None:
                    raise InputError(f"stored frame {it.image_path.name} cannot be read")
                geometry = it.geometry
                if view == "fan" and geometry is not None:
                    image = polar_to_fan(image, geometry)
                    refs.append([CoreBox(*polar_box_to_fan(b.xyxy, geometry), b.label) for b in it.boxes])
                else:
                    refs.append(it.boxes)
                images.append(image)
            predictions = detector.predict(images, conf=0.001, imgsz=p["imgsz"])
            outcome["test_manual"] = detection_metrics(predictions, refs, classes)
        models_dir = data_dir / "models"
        models_dir.mkdir(parents=True, exist_ok=True)
        digest = sha256_file(result.best_weights)
        final = models_dir / f"{digest}.pt"
        if not final.exists():
            tmp = final.with_suffix(".partial")
            shutil.copyfile(result.best_weights, tmp)
            tmp.replace(final)
        with Session(engine_for(spec.db_url, immediate=True)) as session:
            claim_chunk(session, spec)
            kind = "optical" if p.get("modality") == "optical" else f"sonar {view}"
            name = p["name"] or f"{ctx['survey_name']} {kind} (job {spec.job_id})"
            model = DetectionModel(
                name=f"{name} {view}" if p["name"] and n_views > 1 else name,
                survey_id=ctx["survey_id"],
                path=final.name,
                sha256=digest,
                names=classes,
                mapping={},
            )
            session.add(model)
            session.flush()
            outcome["model_id"] = model.id
            job = session.get(Job, spec.job_id)
            assert job is not None
            views = dict((job.result or {}).get("views") or {})
            views[view] = outcome
            session.execute(
                update(Job)
                .where(col(Job.id) == spec.job_id)
                .values(
                    result={"views": views}, cursor=Job.cursor + 1, done=(spec.item_ids[0] + 1) * p["epochs"]
                )
            )
            session.commit()
        shutil.rmtree(work / "data", ignore_errors=True)

    def finish(self, *, session: Session, job: Job) -> dict[str, Any]:
        views = dict((job.result or {}).get("views") or {})
        summary = {
            v: {
                "model_id": o["model_id"],
                "map50": o["val"].get("map50"),
                "test_map50": (o.get("test_manual") or {}).get("all", {}).get("map50"),
            }
            for v, o in views.items()
        }
        best = (
            max(
                summary,
                key=lambda v: (
                    summary[v]["test_map50"]
                    if summary[v]["test_map50"] is not None
                    else summary[v]["map50"] or 0.0
                ),
            )
            if summary
            else None
        )
        return {"views": views, "comparison": summary, "best_view": best}


TASK = TrainTask()
