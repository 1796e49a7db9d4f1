"""Registered YOLO models: upload a .pt (validated by loading it), list them."""

from __future__ import annotations

import json
import os

from fastapi import APIRouter, Request, status
from fastapi.concurrency import run_in_threadpool
from sqlmodel import select

from app.api.uploads import receive_file
from app.core.errors import InputError
from app.deps import SessionDep, SettingsDep, WriteSessionDep
from app.models import DetectionModel, ModelPublic, ModelsPublic
from app.services.surveys import get_survey, survey_classes
from app.store import sha256_file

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
    session: WriteSessionDep,
    settings: SettingsDep,
    survey_id: int,
    name: str | None = None,
    mapping: str | None = None,
) -> DetectionModel:
    """Upload Ultralytics .pt weights for a survey; `mapping` is JSON {model class: survey class}."""
    survey = get_survey(session=session, survey_id=survey_id)
    try:
        class_map = json.loads(mapping) if mapping else {}
    except json.JSONDecodeError as exc:
        raise InputError(f"'mapping' is not JSON: {exc.msg}", field="mapping") from None
    if not isinstance(class_map, dict) or not all(isinstance(v, str) for v in class_map.values()):
        raise InputError("'mapping' must be a JSON object of model class -> survey class", field="mapping")
    settings.ensure_dirs()
    upload = settings.models_dir / f".upload-{os.getpid()}-{id(request)}.pt"
    await receive_file(request, upload, MODEL_MAX_BYTES)
    try:
        classes = survey_classes(session=session, survey_id=survey.id)  # type: ignore[arg-type]

        def validate() -> list[str]:
            from app.ml.yolo import load_detector

            detector = load_detector(upload, classes, class_map or None)
            names = dict(detector.model_names)
            return [str(names[k]) for k in sorted(names)]

        names = await run_in_threadpool(validate)
        digest = sha256_file(upload)
        final = settings.models_dir / f"{digest}.pt"
        os.replace(upload, final)
    finally:
        upload.unlink(missing_ok=True)
    model = DetectionModel(
        name=name or f"model {digest[:8]}",
        survey_id=survey.id,
        path=final.name,
        sha256=digest,
        names=names,
        mapping=class_map,
    )
    session.add(model)
    session.commit()
    session.refresh(model)
    return model


@router.get("", response_model=ModelsPublic)
def list_models(session: SessionDep, survey_id: int | None = None) -> ModelsPublic:
    stmt = select(DetectionModel).order_by(DetectionModel.id)  # type: ignore[arg-type]
    if survey_id is not None:
        stmt = stmt.where(DetectionModel.survey_id == survey_id)
    models = session.exec(stmt).all()
    return ModelsPublic(data=[ModelPublic.model_validate(m) for m in models], count=len(models))
