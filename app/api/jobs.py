"""Jobs: submit, list, read, follow as server-sent events, cancel."""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator

from fastapi import APIRouter, Request, status
from fastapi.responses import StreamingResponse
from sqlmodel import Session

from app.auth import check_role
from app.db import get_engine
from app.jobs.runner import FINISHED
from app.models import Job, JobCreate, JobKind, JobPublic, JobsPublic, Role
from app.services import jobs
from app.web.deps import ExecutorDep, PrincipalDep, SessionDep, UserIdDep, WriteSessionDep

router = APIRouter(prefix="/api/jobs", tags=["jobs"])
EVENT_POLL_S = 0.5


@router.post("", response_model=JobPublic, status_code=status.HTTP_202_ACCEPTED)
def submit_job(body: JobCreate, session: WriteSessionDep, executor: ExecutorDep, user_id: UserIdDep,
               principal: PrincipalDep) -> Job:
    """Queue a job; its parameters are checked now (422 naming the field) and stored with it."""
    # Viewers may export; every other job changes boxes or models and needs a reviewer.
    check_role(principal, Role.viewer if body.kind == JobKind.export else Role.reviewer)
    return jobs.submit_job(
        session=session,
        kind=body.kind,
        survey_id=body.survey_id,
        params=body.params,
        user_id=user_id,
        executor=executor,
    )


@router.get("", response_model=JobsPublic)
def list_jobs(session: SessionDep, survey_id: int | None = None) -> JobsPublic:
    rows = jobs.list_jobs(session=session, survey_id=survey_id)
    return JobsPublic(data=[JobPublic.model_validate(j) for j in rows], count=len(rows))


@router.get("/{job_id}", response_model=JobPublic)
def read_job(job_id: int, session: SessionDep) -> Job:
    return jobs.get_job(session=session, job_id=job_id)


@router.get("/{job_id}/events", response_class=StreamingResponse)
async def job_events(job_id: int, request: Request) -> StreamingResponse:
    """Server-sent events: one JobPublic JSON per `data:` line whenever it changes, until the job ends."""

    def snapshot() -> str:
        with Session(get_engine()) as session:
            return JobPublic.model_validate(jobs.get_job(session=session, job_id=job_id)).model_dump_json()

    first = await asyncio.to_thread(snapshot)  # a 404 before the stream starts

    async def events() -> AsyncIterator[str]:
        last = first
        yield f"data: {first}\n\n"
        while json.loads(last)["status"] not in [s.value for s in FINISHED]:
            if await request.is_disconnected():
                return
            await asyncio.sleep(EVENT_POLL_S)
            current = await asyncio.to_thread(snapshot)
            if current != last:
                last = current
                yield f"data: {current}\n\n"

    return StreamingResponse(
        events(),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )


@router.post("/{job_id}/cancel", response_model=JobPublic)
def cancel_job(job_id: int, session: WriteSessionDep, executor: ExecutorDep) -> Job:
    """Cancel: a queued job at once, a running one after the chunks in progress commit."""
    return jobs.cancel_job(session=session, job_id=job_id, executor=executor)
