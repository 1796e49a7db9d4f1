"""Surveys: list, upload (streamed .zip), detail with counts and calibration, delete."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response, status
from fastapi.concurrency import run_in_threadpool
from sqlmodel import Session

from app.api.uploads import receive_file
from app.db import get_engine
from app.models import SurveyPublic, SurveysPublic
from app.services.ingest import ingest_bundle, staging_upload_path
from app.services.surveys import delete_survey, get_survey, survey_public, surveys_public
from app.web.deps import SessionDep, SettingsDep, WriteSessionDep

router = APIRouter(prefix="/api/surveys", tags=["surveys"])


@router.get("", response_model=SurveysPublic)
def list_surveys(session: SessionDep) -> SurveysPublic:
    return surveys_public(session=session)


@router.post(
    "",
    response_model=SurveyPublic,
    status_code=status.HTTP_201_CREATED,
    openapi_extra={
        "requestBody": {
            "content": {"application/zip": {"schema": {"type": "string", "format": "binary"}}},
            "required": True,
        }
    },
)
async def create_survey(
    request: Request, settings: SettingsDep, name: str | None = None, max_gap_s: float | None = None
) -> SurveyPublic:
    """Upload a survey bundle as a .zip body (or multipart field `file`); 422 lists every problem."""
    upload = staging_upload_path(settings)
    await receive_file(request, upload, settings.upload_max_bytes)
    try:

        def ingest() -> SurveyPublic:
            with Session(get_engine(write=True)) as session:
                survey = ingest_bundle(
                    session=session, settings=settings, path=upload, name=name, max_gap_s=max_gap_s
                )
                return survey_public(session=session, survey=survey)

        return await run_in_threadpool(ingest)
    finally:
        upload.unlink(missing_ok=True)


@router.get("/{survey_id}", response_model=SurveyPublic)
def read_survey(survey_id: int, session: SessionDep) -> SurveyPublic:
    return survey_public(session=session, survey=get_survey(session=session, survey_id=survey_id))


@router.delete("/{survey_id}", status_code=status.HTTP_204_NO_CONTENT)
def remove_survey(survey_id: int, session: WriteSessionDep, settings: SettingsDep) -> Response:
    delete_survey(session=session, settings=settings, survey_id=survey_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)
