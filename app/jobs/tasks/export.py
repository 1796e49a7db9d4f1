"""Export job: a survey's pairs as Ultralytics YOLO, Label Studio or COCO, in chunks, then one .zip.

Chunks write their frames into a staging folder (images hard-linked from the store, label files,
JSON parts); the split is fixed before the first chunk, so a resumed job writes the same files.
`finish` adds data.yaml / tasks.json / the COCO file and packs everything into
`<data_dir>/exports/job_<id>.zip`, served by GET /api/jobs/{id}/download, then applies the retention
settings (KNOTS_EXPORT_KEEP, KNOTS_EXPORT_MAX_AGE_DAYS) to the survey's older exports.
"""

from __future__ import annotations

import json
import os
import shutil
import zipfile
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlmodel import Session, col

from app.core.errors import InputError
from app.core.exchange.coco import coco_document
from app.core.exchange.labelstudio import (
    DEFAULT_IMAGE_ROOT,
    IMAGE_FOLDER,
    image_name,
    labeling_config,
    labelstudio_tasks,
    local_files_url,
    optical_name,
    paired_labeling_config,
)
from app.core.exchange.yolo import IMAGE_SUFFIXES, YoloWriter, plan_yolo_split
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
from app.jobs.tasks.schemas import ExportParams, filters_dict, parse_params
from app.models import Job, JobKind, JobStatus, Survey, utcnow
from app.services.errors import ConflictError, NotFoundError
from app.services.exchange import export_items, frame_stems, pair_rows, select_pairs
from app.services.pairs import PairFilters, filtered_pair_ids
from app.services.surveys import survey_classes

PARAM_KEYS = {
    "format",
    "boxes",
    "view",
    "split",
    "seed",
    "group_gap_s",
    "test_manual",
    "filters",
    "link",
    "model_version",
    "chunk_pairs",
}


# plan, prepare and finish run in the server process and take paths from get_settings(), the same
# settings the executor was started with; chunks take them from their ChunkSpec.


def export_dir(data_dir: Path) -> Path:
    return Path(data_dir) / "exports"


def export_zip(data_dir: Path, job_id: int) -> Path:
    return export_dir(data_dir) / f"job_{job_id}.zip"


def _staging(data_dir: Path, job_id: int) -> Path:
    return export_dir(data_dir) / f"job_{job_id}.staging"


# An export in one of these states has no worker writing to it: its files may go.
DELETABLE = (JobStatus.done, JobStatus.failed, JobStatus.cancelled)


def delete_export(*, session: Session, data_dir: Path, job: Job) -> None:
    """Delete a finished export: its row, then its .zip and any staging folder left behind."""
    if job.kind != JobKind.export:
        raise NotFoundError(f"job {job.id} is a {job.kind.value} job, not an export")
    if job.status not in DELETABLE:
        raise ConflictError(f"export job {job.id} is {job.status.value}; cancel it first, then delete it")
    job_id = int(job.id)  # type: ignore[arg-type]
    session.delete(job)
    session.commit()
    # After the commit: a failed commit leaves the export whole, never a row without its file.
    export_zip(data_dir, job_id).unlink(missing_ok=True)
    shutil.rmtree(_staging(data_dir, job_id), ignore_errors=True)


def prune_exports(
    *,
    session: Session,
    data_dir: Path,
    survey_id: int,
    keep: int,
    max_age_days: float,
    newest_job_id: int,
    now: datetime | None = None,
) -> list[int]:
    """Delete the survey's finished exports beyond the newest `keep` or older than `max_age_days`.

    `newest_job_id` is the export finishing now: it counts as the newest and is never deleted. Failed
    and cancelled exports keep their rows (they say what went wrong) but lose any staging folder.
    Returns the ids of the exports deleted. `keep` 0 and `max_age_days` 0 switch either rule off.
    """
    others = (
        session.execute(
            select(Job)
            .where(
                col(Job.kind) == JobKind.export,
                col(Job.survey_id) == survey_id,
                col(Job.id) != newest_job_id,
                col(Job.status).in_(DELETABLE),
            )
            .order_by(col(Job.id).desc())
        )
        .scalars()
        .all()
    )
    for job in others:
        if job.status != JobStatus.done:
            shutil.rmtree(_staging(data_dir, int(job.id)), ignore_errors=True)  # type: ignore[arg-type]
    done = [j for j in others if j.status == JobStatus.done]
    doomed = {int(j.id) for j in done[max(keep - 1, 0) :]} if keep else set()  # type: ignore[arg-type]
    if max_age_days:
        cutoff = (now or utcnow()) - timedelta(days=max_age_days)
        for job in done:
            finished = job.finished_at or job.created_at
            if (finished if finished.tzinfo else finished.replace(tzinfo=UTC)) < cutoff:
                doomed.add(int(job.id))  # type: ignore[arg-type]
    for job in done:
        if int(job.id) in doomed:  # type: ignore[arg-type]
            delete_export(session=session, data_dir=data_dir, job=job)
    return sorted(doomed)


class ExportTask:
    def validate(self, *, session: Session, survey_id: int | None, params: dict[str, Any]) -> dict[str, Any]:
        check_survey_and_params(
            session=session, survey_id=survey_id, params=params, allowed=PARAM_KEYS, job_name="an export"
        )
        p = parse_params(ExportParams, params)
        filters = filters_dict(p.filters)
        PairFilters.from_dict(filters)
        # Writing a pair is cheap (a link and a small file), so chunks are large (ExportParams.chunk_pairs,
        # 500): per-chunk overhead would otherwise dominate (25 pairs per chunk: 184 pairs/s; 500: over 800).
        return p.model_dump(exclude={"filters", "model_version"}) | {
            "filters": filters,
            "model_version": p.model_version or "knots-auto",
        }

    def plan(self, *, session: Session, job: Job) -> list[int]:
        assert job.survey_id is not None
        ids = filtered_pair_ids(
            session=session, survey_id=job.survey_id, filters=PairFilters.from_dict(job.params.get("filters"))
        )
        from app.config import get_settings

        store = ImageStore(get_settings().store_dir)
        rows = select_pairs(
            pair_rows(session=session, store=store, survey_id=job.survey_id, pair_ids=ids),
            job.params["boxes"],
        )
        if not rows:
            raise InputError(
                f"no pairs to export with {job.params['boxes']} boxes; label or review some first",
                field="boxes",
            )
        return [r.pair_id for r in rows]

    def prepare(self, *, session: Session, job: Job) -> dict[str, Any]:
        from app.config import get_settings

        settings = get_settings()
        survey = session.get(Survey, job.survey_id)
        if survey is None:
            raise NotFoundError("the survey was deleted")
        assert survey.id is not None
        p = job.params
        sonar_stems, optical_stems = frame_stems(session=session, survey_id=survey.id)
        planned = set(job.plan or [])
        context: dict[str, Any] = {
            "survey_id": survey.id,
            "classes": survey_classes(session=session, survey_id=survey.id),
            # computed once: a chunk would otherwise read every pair of the survey to make names unique
            "stems": {str(k): v for k, v in sonar_stems.items() if k in planned},
            "optical_stems": {str(k): v for k, v in optical_stems.items()},
        }
        staging = _staging(settings.data_dir, job.id)  # type: ignore[arg-type]
        if p["format"] == "yolo":
            store = ImageStore(settings.store_dir)
            rows = pair_rows(
                session=session,
                store=store,
                survey_id=survey.id,
                pair_ids=job.plan,
                stems=(sonar_stems, optical_stems),
            )
            assignment, n_groups = plan_yolo_split(
                [r.timestamp_s for r in rows],
                [r.is_manual for r in rows],
                split=p["split"],
                seed=p["seed"],
                group_gap_s=p["group_gap_s"],
                test_manual=p["test_manual"],
            )
            context["assignment"] = {str(r.pair_id): s for r, s in zip(rows, assignment, strict=True)}
            context["n_groups"] = n_groups
            YoloWriter(staging, context["classes"]).make_dirs(sorted(set(assignment)))
        else:
            (staging / "parts").mkdir(parents=True, exist_ok=True)
        return context

    def run_chunk(self, spec: ChunkSpec) -> None:
        ctx = spec.context
        data_dir = Path(spec.data_dir)
        store = ImageStore(data_dir / "store")
        staging = _staging(data_dir, spec.job_id)
        with Session(engine_for(spec.db_url)) as session:
            if not chunk_may_run(session, spec.job_id):
                raise ChunkSkipped("job no longer running")
            job = session.get(Job, spec.job_id)
            survey = session.get(Survey, ctx["survey_id"])
            assert job is not None and survey is not None and survey.id is not None
            p = job.params
            stems = (
                {int(k): v for k, v in ctx["stems"].items()},
                {int(k): v for k, v in ctx["optical_stems"].items()},
            )
            rows = pair_rows(
                session=session,
                store=store,
                survey_id=survey.id,
                pair_ids=spec.item_ids,
                stems=stems,
            )
            items = export_items(
                session=session, survey=survey, rows=rows, choice=p["boxes"], test_manual=p["test_manual"]
            )
        if p["format"] == "yolo":
            writer = YoloWriter(staging, ctx["classes"], view=p["view"], link=p["link"])
            for row, item in zip(rows, items, strict=True):
                if item.image_path.suffix.lower() not in IMAGE_SUFFIXES:
                    raise InputError(
                        f"stored image type {item.image_path.suffix} is not one Ultralytics reads"
                    )
                writer.write(item, ctx["assignment"][str(row.pair_id)])
        elif p["format"] == "labelstudio":
            # The images travel in the zip, under the names the tasks' local-files URLs give them.
            tasks = labelstudio_tasks(
                items,
                ctx["classes"],
                image_url=lambda item: local_files_url(DEFAULT_IMAGE_ROOT, image_name(item)),
                optical_url=lambda item: local_files_url(DEFAULT_IMAGE_ROOT, optical_name(item)),
                model_version=p["model_version"],
            )
            for row, task in zip(rows, tasks, strict=True):
                task["data"]["pair_id"] = row.pair_id
            for item in items:
                _link(item.image_path, staging / IMAGE_FOLDER / image_name(item))
                if item.optical_path is not None:
                    _link(item.optical_path, staging / IMAGE_FOLDER / optical_name(item))
            _write_part(staging / "parts" / f"{spec.chunk:06d}.json", {"tasks": tasks})
        else:
            doc = coco_document(items, ctx["classes"])
            for image, row in zip(doc["images"], rows, strict=True):
                image["id"] = row.pair_id  # ids stable across chunks; annotations renumbered at the end
            ids = {k + 1: row.pair_id for k, row in enumerate(rows)}
            for ann in doc["annotations"]:
                ann["image_id"] = ids[ann["image_id"]]
            _write_part(staging / "parts" / f"{spec.chunk:06d}.json", doc)
        with Session(engine_for(spec.db_url, immediate=True)) as session:
            claim_chunk(session, spec)
            record_progress(session, spec.job_id, len(spec.item_ids))
            session.commit()

    def finish(self, *, session: Session, job: Job) -> dict[str, Any]:
        from app.config import get_settings

        settings = get_settings()
        staging = _staging(settings.data_dir, job.id)  # type: ignore[arg-type]
        classes = survey_classes(session=session, survey_id=job.survey_id)  # type: ignore[arg-type]
        p = job.params
        result: dict[str, Any] = {
            "format": p["format"],
            "boxes": p["boxes"],
            "view": p["view"],
            "pairs": job.total,
        }
        if p["format"] == "yolo":
            splits = [s for s in ("train", "val", "test") if (staging / "labels" / s).is_dir()]
            YoloWriter(staging, classes).write_data_yaml(splits)
            result["splits"] = {s: sum(1 for _ in (staging / "labels" / s).iterdir()) for s in splits}
            result["boxes"] = sum(
                len(f.read_text().splitlines()) for s in splits for f in (staging / "labels" / s).iterdir()
            )
        else:
            parts = sorted((staging / "parts").glob("*.json"))
            docs = [json.loads(f.read_text()) for f in parts]
            if p["format"] == "labelstudio":
                tasks = [t for d in docs for t in d["tasks"]]
                (staging / "tasks.json").write_text(json.dumps(tasks, indent=1))
                (staging / "config.xml").write_text(labeling_config(classes))
                (staging / "config_paired.xml").write_text(paired_labeling_config(classes))
                result["tasks"] = len(tasks)
            else:
                merged = {
                    k: v
                    for k, v in (docs[0] if docs else coco_document([], classes)).items()
                    if k not in ("images", "annotations")
                }
                merged["images"] = [im for d in docs for im in d["images"]]
                merged["annotations"] = [a for d in docs for a in d["annotations"]]
                for n, ann in enumerate(merged["annotations"], start=1):
                    ann["id"] = n
                (staging / "coco.json").write_text(json.dumps(merged))
                result["annotations"] = len(merged["annotations"])
            shutil.rmtree(staging / "parts")
        target = export_zip(settings.data_dir, job.id)  # type: ignore[arg-type]
        _zip_folder(staging, target)
        shutil.rmtree(staging, ignore_errors=True)
        result.update(download=f"/api/jobs/{job.id}/download", size_bytes=target.stat().st_size)
        removed = prune_exports(
            session=session,
            data_dir=settings.data_dir,
            survey_id=job.survey_id,  # type: ignore[arg-type]
            keep=settings.export_keep,
            max_age_days=settings.export_max_age_days,
            newest_job_id=job.id,  # type: ignore[arg-type]
        )
        if removed:
            result["removed_exports"] = removed
        return result


def _write_part(path: Path, data: Any) -> None:
    tmp = path.with_suffix(".partial")
    tmp.write_text(json.dumps(data))
    os.replace(tmp, path)


def _link(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.unlink(missing_ok=True)
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


def _zip_folder(folder: Path, target: Path) -> None:
    """Pack a folder (images stored, text deflated) into ``target`` atomically."""
    tmp = target.with_suffix(".partial")
    with zipfile.ZipFile(tmp, "w") as zf:
        for path in sorted(folder.rglob("*")):
            if path.is_file():
                kind = zipfile.ZIP_STORED if path.suffix.lower() in IMAGE_SUFFIXES else zipfile.ZIP_DEFLATED
                zf.write(path, path.relative_to(folder).as_posix(), compress_type=kind)
    os.replace(tmp, target)


TASK = ExportTask()
