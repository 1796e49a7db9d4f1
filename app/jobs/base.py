"""What a job kind provides, and what every chunk gets: plain ids, paths and parameters."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

from sqlalchemy import insert, select, update
from sqlalchemy.exc import IntegrityError
from sqlmodel import Session, col

from app.core.errors import InputError
from app.models import Job, JobChunk, JobStatus, Survey, utcnow


@dataclass(frozen=True)
class ChunkSpec:
    """Everything a chunk needs; picklable, shares no memory with the web process."""

    db_url: str
    data_dir: str
    job_id: int
    chunk: int
    item_ids: list[int]
    context: dict[str, Any] = field(default_factory=dict)


class Task(Protocol):
    """A job kind: plans its items, prepares shared context, runs chunks, sums up."""

    def validate(self, *, session: Session, survey_id: int | None, params: dict[str, Any]) -> dict[str, Any]:
        """Check the parameters at submission (raise InputError); returns them normalised."""
        ...

    def plan(self, *, session: Session, job: Job) -> list[int]:
        """The item ids (e.g. pair ids) in processing order, fixed at first start."""
        ...

    def prepare(self, *, session: Session, job: Job) -> dict[str, Any]:
        """Context shared by every chunk of this run (JSON-able)."""
        ...

    def run_chunk(self, spec: ChunkSpec) -> None:
        """Compute one chunk and commit its results with `commit_chunk`; runs in a worker process."""
        ...

    def finish(self, *, session: Session, job: Job) -> dict[str, Any]:
        """The job's result once every chunk is committed."""
        ...


class ChunkSkipped(Exception):
    """The chunk was already committed by another worker, or the job is no longer running."""


def chunk_may_run(session: Session, job_id: int) -> bool:
    row = session.execute(
        select(col(Job.status), col(Job.cancel_requested)).where(col(Job.id) == job_id)
    ).first()
    return row is not None and row[0] == JobStatus.running and not row[1]


def ensure_may_run(session: Session, job_id: int) -> None:
    """Raise ChunkSkipped once the job has stopped running or is asked to cancel."""
    if not chunk_may_run(session, job_id):
        raise ChunkSkipped("job no longer running")


def running_job_and_survey(session: Session, spec: ChunkSpec) -> tuple[Job, Survey]:
    """The chunk's job and the survey of its context, once `ensure_may_run` lets the chunk run."""
    ensure_may_run(session, spec.job_id)
    job = session.get(Job, spec.job_id)
    survey = session.get(Survey, spec.context["survey_id"])
    assert job is not None and survey is not None and survey.id is not None
    return job, survey


def claim_chunk(session: Session, spec: ChunkSpec) -> None:
    """First write of a chunk's transaction: marks it done, or raises ChunkSkipped if it already is."""
    try:
        session.execute(
            insert(JobChunk).values(
                job_id=spec.job_id, chunk=spec.chunk, n_items=len(spec.item_ids), committed_at=utcnow()
            )
        )
    except IntegrityError:
        session.rollback()
        raise ChunkSkipped(f"chunk {spec.chunk} of job {spec.job_id} is already committed") from None


def record_progress(session: Session, job_id: int, n_items: int) -> None:
    """Add the chunk's items to the job's progress, with rate and ETA (same transaction as the results)."""
    session.execute(
        update(Job).where(col(Job.id) == job_id).values(done=Job.done + n_items, cursor=Job.cursor + 1)
    )
    done, total, run_start_done, run_started_at = session.execute(
        select(col(Job.done), col(Job.total), col(Job.run_start_done), col(Job.run_started_at))
        .where(col(Job.id) == job_id)
    ).one()
    if run_started_at is None:
        return
    elapsed_s = max((utcnow() - run_started_at).total_seconds(), 1e-6)
    rate = (done - run_start_done) / elapsed_s
    eta = (total - done) / rate if rate > 0 else None
    session.execute(update(Job).where(col(Job.id) == job_id).values(rate_per_s=rate, eta_s=eta))


def check_survey_and_params(
    *, session: Session, survey_id: int | None, params: dict[str, Any], allowed: set[str], job_name: str
) -> None:
    """Refuse a job for a missing survey or with parameters the task does not know."""
    from app.models import Survey
    from app.services.errors import NotFoundError

    if survey_id is None or session.get(Survey, survey_id) is None:
        raise NotFoundError(f"survey {survey_id} not found; {job_name} needs an existing survey_id")
    unknown = sorted(set(params) - allowed)
    if unknown:
        raise InputError(
            f"unknown job parameter(s) {', '.join(unknown)}; use {', '.join(sorted(allowed))}",
            field="params",
        )
