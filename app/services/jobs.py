"""Jobs: the one way a job is queued (API, CLI and demo alike), and reading and cancelling them."""

from __future__ import annotations

from typing import Any

from sqlmodel import Session, col, select

from app.jobs.runner import Executor, request_cancel
from app.jobs.tasks import get_task
from app.models import Job, JobKind
from app.services.errors import found


def submit_job(
    *,
    session: Session,
    kind: JobKind,
    survey_id: int | None,
    params: dict[str, Any],
    user_id: int | None = None,
    executor: Executor | None = None,
) -> Job:
    """Check the parameters with the job's task (an InputError naming the field), store the job with
    what the check resolved, and hand it to `executor` when one runs here."""
    checked = get_task(kind).validate(session=session, survey_id=survey_id, params=dict(params))
    job = Job(kind=kind, survey_id=survey_id, params=checked, user_id=user_id)
    session.add(job)
    session.commit()
    session.refresh(job)
    if executor is not None:
        executor.submit(job.id)  # type: ignore[arg-type]
    return job


def get_job(*, session: Session, job_id: int) -> Job:
    return found(session.get(Job, job_id), f"job {job_id} not found; list jobs at GET /api/jobs")


def list_jobs(*, session: Session, survey_id: int | None = None) -> list[Job]:
    """Newest first; only the survey's with `survey_id`."""
    stmt = select(Job).order_by(col(Job.id).desc())
    if survey_id is not None:
        stmt = stmt.where(Job.survey_id == survey_id)
    return list(session.exec(stmt).all())


def cancel_job(*, session: Session, job_id: int, executor: Executor | None = None) -> Job:
    """Cancel: a queued job at once, a running one after the chunks in progress commit."""
    job = request_cancel(session, get_job(session=session, job_id=job_id))
    if executor is not None:
        executor.cancel(job_id)
    return job
