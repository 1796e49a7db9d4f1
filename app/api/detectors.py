"""Detectors at /api/models: upload a YOLO .pt (checked by loading it weights-only), list them."""

from __future__ import annotations

import json
import os

from fastapi import APIRouter, Request, status
from fastapi.concurrency import run_in_threadpool
from sqlmodel import Session, select

from app.api.uploads import receive_file
from app.core.errors import JSON_TOO_DEEP, InputError
from app.db import get_engine
from app.image_store import sha256_file
from app.models import DetectionModel, ModelPublic, ModelsPublic
from app.services.surveys import get_survey, survey_classes
from app.web.deps import SessionDep, SettingsDep

router = APIRouter(prefix="/api/models", tags=["models"])
MODEL_MAX_BYTES = 2 * 1024**3


@router.post(
    "",
    response_model=ModelPublic,
    status_code=status.HTTP_201_CREATED,
    openapi_extra={
        "requestBody": {
            "content": {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}}},
            "required": True,
        }
    },
)
async def upload_model(
    request: Request,
    session: SessionDep,
    settings: SettingsDep,
    survey_id: int,
    name: str | None = None,
    mapping: str | None = None,
) -> DetectionModel:
    """Upload Ultralytics .pt weights for a survey (admins); `mapping` is JSON {model class: survey class}.

    The file is checked without unpickling it (app.ml.yolo.read_checkpoint: weights only, the classes of
    a detection checkpoint and nothing else). It streams to a staging file first; the database write
    lock is taken only for the final insert, so saves of other users go on during a long upload.
    """
    survey = get_survey(session=session, survey_id=survey_id)
    classes = survey_classes(session=session, survey_id=survey.id)  # type: ignore[arg-type]
    session.close()  # a read session: nothing of it is held while the body streams in
    try:
        class_map = json.loads(mapping) if mapping else {}
    except json.JSONDecodeError as exc:
        raise InputError(f"'mapping' is not JSON: {exc.msg}", field="mapping") from None
    except RecursionError:
        raise InputError(f"'mapping': {JSON_TOO_DEEP}", field="mapping") from None
    if not isinstance(class_map, dict) or not all(isinstance(v, str) for v in class_map.values()):
        raise InputError("'mapping' must be a JSON object of model class -> survey class", field="mapping")
    settings.ensure_dirs()
    upload = settings.models_dir / f".upload-{os.getpid()}-{id(request)}.pt"
    await receive_file(request, upload, MODEL_MAX_BYTES)
    try:

        def validate() -> list[str]:
            from app.ml.yolo import load_detector

            detector = load_detector(upload, classes, class_map or None)
            names = dict(detector.model_names)
            return [str(names[k]) for k in sorted(names)]

        names = await run_in_threadpool(validate)
        digest = await run_in_threadpool(sha256_file, upload)
        final = settings.models_dir / f"{digest}.pt"
        os.replace(upload, final)
    finally:
        upload.unlink(missing_ok=True)

    def register() -> DetectionModel:
        # The one write: its own short transaction, in a worker thread (it may queue for the lock).
        with Session(get_engine(write=True), expire_on_commit=False) as write:
            model = DetectionModel(
                name=name or f"model {digest[:8]}",
                survey_id=survey.id,
                path=final.name,
                sha256=digest,
                names=names,
                mapping=class_map,
            )
            write.add(model)
            write.commit()  # nothing is read afterwards: a read would take the write lock again
            return model

    return await run_in_threadpool(register)


@router.get("", response_model=ModelsPublic)
def list_models(session: SessionDep, survey_id: int | None = None) -> ModelsPublic:
    stmt = select(DetectionModel).order_by(DetectionModel.id)  # type: ignore[arg-type]
    if survey_id is not None:
        stmt = stmt.where(DetectionModel.survey_id == survey_id)
    models = session.exec(stmt).all()
    return ModelsPublic(data=[ModelPublic.model_validate(m) for m in models], count=len(models))
