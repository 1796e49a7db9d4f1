"""Exchange: download or delete a finished export job's .zip; import Label Studio / YOLO / COCO boxes."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from typing import Any, Literal

from fastapi import APIRouter, Request, Response, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse
from sqlmodel import Session

from app.api.uploads import receive_file
from app.db import get_engine
from app.jobs.tasks.export import delete_export, export_zip
from app.models import BoxSource, Job, JobKind, JobStatus, Modality
from app.services.errors import NotFoundError
from app.services.exchange import IMPORT_MAX_BYTES, import_frames, read_import, store_imported
from app.services.surveys import get_survey, survey_classes
from app.web.deps import SessionDep, SettingsDep, UserIdDep, WriteSessionDep

router = APIRouter(tags=["exchange"])


@router.get("/api/jobs/{job_id}/download", response_class=FileResponse)
def download_export(job_id: int, session: SessionDep, settings: SettingsDep) -> FileResponse:
    """The .zip an export job wrote (YOLO data set, Label Studio tasks + configs, or COCO JSON)."""
    job = session.get(Job, job_id)
    if job is None or job.kind != JobKind.export:
        raise NotFoundError(f"export job {job_id} not found; start one with POST /api/jobs (kind 'export')")
    path = export_zip(settings.data_dir, job_id)
    if job.status != JobStatus.done or not path.is_file():
        raise NotFoundError(f"export job {job_id} is {job.status.value}; its download exists once it is done")
    fmt = job.params.get("format", "export")
    return FileResponse(
        path, media_type="application/zip", filename=f"survey{job.survey_id}-{fmt}-job{job_id}.zip"
    )


@router.delete("/api/exports/{job_id}", status_code=status.HTTP_204_NO_CONTENT)
def delete_export_job(job_id: int, session: WriteSessionDep, settings: SettingsDep) -> Response:
    """Delete a finished export: its .zip and its job row (409 while it is queued or running)."""
    job = session.get(Job, job_id)
    if job is None or job.kind != JobKind.export:
        raise NotFoundError(f"export job {job_id} not found; list them at GET /api/jobs")
    delete_export(session=session, data_dir=settings.data_dir, job=job)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.post(
    "/api/surveys/{survey_id}/import",
    openapi_extra={
        "requestBody": {
            "content": {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}}},
            "required": True,
        }
    },
)
async def import_boxes(
    survey_id: int,
    request: Request,
    session: SessionDep,
    settings: SettingsDep,
    user_id: UserIdDep,
    format: Literal["labelstudio", "yolo", "coco"] = "labelstudio",  # noqa: A002 (the API's word)
    modality: Modality = Modality.sonar,
    source: Literal["imported", "manual"] = "imported",
    ls_source: Literal["annotations", "predictions"] = "annotations",
    replace: bool = False,
    view: Literal["polar", "fan"] = "polar",
) -> dict[str, Any]:
    """Import boxes from a Label Studio export (.json/.zip), a zipped YOLO label folder or a COCO file.

    Frames are matched by file name; the answer lists what matched and what did not, and why.
    `view=fan`: YOLO labels drawn on the fan images of a fan-view export (sonar only), stored in polar.
    `imported` boxes replace earlier imported ones of the same pairs; `manual` boxes are only
    added to pairs without manual boxes unless `replace` is true.
    """
    survey = get_survey(session=session, survey_id=survey_id)
    session.close()  # a read session: nothing of it is held while the body streams in
    settings.ensure_dirs()
    work = Path(tempfile.mkdtemp(prefix="import-", dir=settings.staging_dir))
    try:
        upload = work / "upload"  # `work` is this request's own folder; messages name "upload"
        await receive_file(request, upload, IMPORT_MAX_BYTES)

        def read() -> tuple[Any, dict[str, list[int]]]:
            with Session(get_engine()) as reader:
                classes = survey_classes(session=reader, survey_id=survey.id)  # type: ignore[arg-type]
                frames, pairs_by_stem = import_frames(session=reader, survey=survey, modality=modality)
            report = read_import(
                upload,
                format,
                survey=survey,
                modality=modality,
                frames=frames,
                classes=classes,
                work=work,
                ls_source=ls_source,
                view=view,
            )
            return report, pairs_by_stem

        report, pairs_by_stem = await run_in_threadpool(read)

        def store() -> dict[str, Any]:
            # The one write transaction, in a worker thread: only it takes the write lock.
            with Session(get_engine(write=True)) as writer:
                return store_imported(
                    session=writer,
                    survey=survey,
                    report=report,
                    pairs_by_stem=pairs_by_stem,
                    modality=modality,
                    source=BoxSource(source),
                    user_id=user_id,
                    replace=replace,
                )

        stored = await run_in_threadpool(store)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return report.as_dict() | {"stored": stored}
