"""Exchange: download a finished export job's .zip; import Label Studio / YOLO / COCO boxes into a survey."""

from __future__ import annotations

import os
import shutil
import tempfile
import zipfile
from pathlib import Path
from typing import Any, Literal

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse

from app.api.uploads import receive_file
from app.core.bundle import safe_extract_zip
from app.core.errors import InputError
from app.core.exchange import import_coco, import_labelstudio, import_yolo
from app.deps import SessionDep, SettingsDep, UserIdDep, WriteSessionDep
from app.jobs.tasks.export import export_zip
from app.models import BoxSource, Job, JobKind, JobStatus, Modality
from app.services.boxes import survey_geometry
from app.services.errors import NotFoundError
from app.services.exchange import import_frames, store_imported
from app.services.pairs import get_survey, survey_classes

router = APIRouter(tags=["exchange"])
IMPORT_MAX_BYTES = 1024**3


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


def _read_upload(
    path: Path,
    fmt: str,
    frames: dict[str, tuple[int, int]],
    classes: list[str],
    ls_source: str,
    view: str,
    work: Path,
    geometry: Any = None,
) -> Any:
    if view == "fan" and fmt != "yolo":
        raise InputError("view=fan applies to YOLO labels drawn on fan images; leave it out", field="view")
    if fmt == "labelstudio":
        return import_labelstudio(path, frames, classes, source=ls_source)
    if fmt == "coco":
        if zipfile.is_zipfile(path):
            raise InputError("send the COCO .json file itself, not a .zip", field="format")
        return import_coco(path, frames, classes)
    # YOLO label files come as a .zip of a folder (an export, Label Studio's YOLO export, labels/)
    if not zipfile.is_zipfile(path):
        raise InputError("send YOLO labels as a .zip of their folder", field="format")
    folder = work / "labels"
    folder.mkdir()
    safe_extract_zip(path, folder, max_total_bytes=4 * IMPORT_MAX_BYTES)
    if view == "fan":
        # Labels drawn on the fan images of a fan-view export: mapped back to the polar frames.
        return import_yolo(folder, frames, classes, view="fan", geometries=dict.fromkeys(frames, geometry))
    return import_yolo(folder, frames, classes)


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
    session: WriteSessionDep,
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
    settings.ensure_dirs()
    work = Path(tempfile.mkdtemp(prefix="import-", dir=settings.staging_dir))
    try:
        upload = work / f"upload-{os.getpid()}"
        await receive_file(request, upload, IMPORT_MAX_BYTES)
        classes = survey_classes(session=session, survey_id=survey.id)  # type: ignore[arg-type]
        frames, pairs_by_stem = import_frames(session=session, survey=survey, modality=modality)
        if view == "fan" and modality != Modality.sonar:
            raise InputError("view=fan is for sonar labels; optical frames have no fan view", field="view")
        geometry = survey_geometry(survey) if view == "fan" else None
        report = await run_in_threadpool(
            _read_upload, upload, format, frames, classes, ls_source, view, work, geometry
        )
        stored = store_imported(
            session=session,
            survey=survey,
            report=report,
            pairs_by_stem=pairs_by_stem,
            modality=modality,
            source=BoxSource(source),
            user_id=user_id,
            replace=replace,
        )
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return report.as_dict() | {"stored": stored}
