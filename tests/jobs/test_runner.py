"""The dispatcher's end-of-job decision: a cancel that lands while the last chunk runs ends the job
`cancelled`, not `done` (a training job has a single chunk per view, so this is the usual case)."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Any

import pytest
from sqlalchemy import update
from sqlmodel import Session

from app.config import Settings
from app.db import engine_for
from app.jobs import runner
from app.jobs.base import ChunkSkipped, ChunkSpec
from app.models import Job, JobKind, JobStatus

# tests/jobs' own client runs a dispatcher, which would pick up the job this test hands its own executor
# (and leave it running when shut down at the test's end): the server tests' client runs none.
from tests.api.conftest import client  # noqa: F401


class _OneChunkTask:
    """Plans one chunk; the chunk asks for a cancel itself (as a user would mid-run), then stops for it
    or, with ``stop_for_cancel=False``, commits anyway."""

    def __init__(self, stop_for_cancel: bool) -> None:
        self.stop_for_cancel = stop_for_cancel
        self.finished = False

    def plan(self, *, session: Session, job: Job) -> list[int]:
        return [1]

    def prepare(self, *, session: Session, job: Job) -> dict[str, Any]:
        return {}

    def run_chunk(self, spec: ChunkSpec) -> None:
        with Session(engine_for(spec.db_url)) as session:
            session.execute(update(Job).where(Job.id == spec.job_id).values(cancel_requested=True))
            session.commit()
        if self.stop_for_cancel:
            raise ChunkSkipped("cancelled")

    def finish(self, *, session: Session, job: Job) -> dict[str, Any]:
        self.finished = True
        return {"finished": True}


@pytest.mark.parametrize(
    ("stop_for_cancel", "expected"), [(True, JobStatus.cancelled), (False, JobStatus.done)]
)
def test_cancel_during_the_last_chunk(
    settings: Settings,
    session: Session,
    monkeypatch: pytest.MonkeyPatch,
    stop_for_cancel: bool,
    expected: JobStatus,
) -> None:
    task = _OneChunkTask(stop_for_cancel)
    monkeypatch.setattr(runner, "get_task", lambda kind: task)
    executor = runner.LocalExecutor(settings)
    pool = ThreadPoolExecutor(max_workers=1)  # the chunk function runs here, so the patched task is seen
    monkeypatch.setattr(executor, "_get_pool", lambda: pool)
    job = Job(kind=JobKind.export, params={})
    session.add(job)
    session.commit()
    job_id = job.id
    session.rollback()  # end the read that fetched the id, so the next read sees the executor's writes
    try:
        executor._run(job_id)  # type: ignore[arg-type]
    finally:
        pool.shutdown(wait=True)
    row = session.get(Job, job_id)
    assert row is not None and row.status == expected
    # A job whose only chunk stopped for the cancel must not be summarised as a finished one.
    assert task.finished is (expected == JobStatus.done)
