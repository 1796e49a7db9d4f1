"""The executor interface and its local implementation: a dispatcher thread feeding a process pool.

Every chunk is a plain function call on a `ChunkSpec` (ids, paths, parameters) that opens its own
database session and commits its results together with the job's progress. Nothing here assumes
that the workers share memory with the web server: `app.jobs.rq_executor.RQExecutor` runs the same
chunks on Redis-queued `knots worker` processes on other machines (`make_executor` picks it).
"""

from __future__ import annotations

import logging
import multiprocessing
import signal
import threading
import traceback
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Protocol

from sqlalchemy import select, update
from sqlmodel import Session, col

from app.config import Settings
from app.core.errors import KnotsError
from app.db import engine_for
from app.jobs.base import ChunkSkipped, ChunkSpec
from app.jobs.tasks import get_task
from app.models import Job, JobChunk, JobStatus, utcnow

log = logging.getLogger("knots.jobs")

ACTIVE = (JobStatus.queued, JobStatus.running, JobStatus.interrupted)
FINISHED = (JobStatus.done, JobStatus.failed, JobStatus.cancelled)


class Executor(Protocol):
    """Runs jobs whose rows say `queued` or `interrupted`; the Job table is the only shared state."""

    def start(self) -> None: ...

    def submit(self, job_id: int) -> None: ...

    def cancel(self, job_id: int) -> None: ...

    def shutdown(self) -> None: ...


def run_chunk(kind: str, spec: ChunkSpec) -> int:
    """Worker entry point: run one chunk; returns the number of items it committed (0 if skipped)."""
    import cv2

    # One process per core already: OpenCV's own threads would only oversubscribe the cores.
    cv2.setNumThreads(1)
    try:
        get_task(kind).run_chunk(spec)
    except ChunkSkipped:
        return 0
    return len(spec.item_ids)


def _ignore_interrupts() -> None:
    """Worker start: Ctrl+C reaches the terminal's whole process group, workers included; the server
    process stops them through the pool (after their chunk commits) instead of each dying mid-chunk."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def mark_interrupted(session: Session) -> int:
    """On start: jobs left `running` by a dead server become `interrupted` (and are resumed)."""
    result = session.execute(
        update(Job).where(col(Job.status) == JobStatus.running).values(status=JobStatus.interrupted)
    )
    session.commit()
    return int(result.rowcount)  # type: ignore[attr-defined]


def request_cancel(session: Session, job: Job) -> Job:
    """Cancel a job: a queued one at once, a running one between chunks."""
    if job.status in FINISHED:
        return job
    if job.status in (JobStatus.queued, JobStatus.interrupted):
        job.status = JobStatus.cancelled
        job.finished_at = utcnow()
    job.cancel_requested = True
    session.add(job)
    session.commit()
    session.refresh(job)
    return job


class Dispatcher:
    """What every executor shares: a thread that takes queued or interrupted jobs in order, starts each
    (plan, prepare, the chunks still to run) and ends it; `_run_chunks` is where executors differ.

    The dispatcher is one per database (`knots serve`'s, or the app's with one web process): on start it
    marks the jobs a dead dispatcher left running as interrupted and resumes them.
    """

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.db_url = settings.db_url
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _engine(self):  # type: ignore[no-untyped-def]
        return engine_for(self.db_url, self.settings.busy_timeout_ms, immediate=True)

    def start(self) -> None:
        if self._thread is not None:
            return
        with Session(self._engine()) as session:
            count = mark_interrupted(session)
        if count:
            log.warning("%d job(s) were interrupted by a restart; resuming them", count)
        self._thread = threading.Thread(target=self._loop, name="knots-jobs", daemon=True)
        self._thread.start()

    def submit(self, job_id: int) -> None:
        self._wake.set()

    def cancel(self, job_id: int) -> None:
        self._wake.set()

    def shutdown(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=30)
            self._thread = None

    def _next_job_id(self) -> int | None:
        with Session(self._engine()) as session:
            return session.execute(
                select(col(Job.id))
                .where(col(Job.status).in_([JobStatus.queued, JobStatus.interrupted]))
                .order_by(col(Job.id))
                .limit(1)
            ).scalar()

    def _loop(self) -> None:
        while not self._stop.is_set():
            job_id = self._next_job_id()
            if job_id is None:
                self._wake.wait(timeout=1.0)
                self._wake.clear()
                continue
            try:
                self._run(job_id)
            except Exception as exc:  # a job's failure must not stop the dispatcher
                log.exception("job %s failed", job_id)
                self._finish(job_id, JobStatus.failed, error=_describe(exc))

    def _finish(
        self, job_id: int, status: JobStatus, *, error: str | None = None, result: dict | None = None
    ) -> None:  # type: ignore[type-arg]
        with Session(self._engine()) as session:
            values: dict = {"status": status, "finished_at": utcnow(), "eta_s": None}  # type: ignore[type-arg]
            if error is not None:
                values["error"] = error
            if result is not None:
                values["result"] = result
            session.execute(update(Job).where(col(Job.id) == job_id).values(**values))
            session.commit()

    def _run(self, job_id: int) -> None:
        with Session(self._engine()) as session:
            # The job row is claimed under a row lock: of two dispatchers that see it queued, one
            # starts it and the other finds it running (no-op on SQLite, whose write lock covers it).
            job = session.get(Job, job_id, with_for_update=True)
            if job is None or job.status not in (JobStatus.queued, JobStatus.interrupted):
                return
            if job.cancel_requested:
                job.status, job.finished_at = JobStatus.cancelled, utcnow()
                session.commit()
                return
            task = get_task(job.kind)
            job.status = JobStatus.running
            job.error = None
            now = utcnow()
            job.started_at = job.started_at or now
            if job.plan is None:
                job.plan = task.plan(session=session, job=job)
                job.total = len(job.plan)
            job.run_started_at, job.run_start_done = now, job.done
            session.commit()
            session.refresh(job)
            context = task.prepare(session=session, job=job)
            session.commit()
            plan = list(job.plan or [])
            done_chunks = set(
                session.execute(select(col(JobChunk.chunk)).where(col(JobChunk.job_id) == job_id)).scalars()
            )
            kind = job.kind.value
        size = max(1, int(job.params.get("chunk_pairs") or self.settings.chunk_pairs))
        pending = [
            ChunkSpec(
                self.db_url,
                str(self.settings.data_dir.resolve()),
                job_id,
                index,
                plan[start : start + size],
                context,
            )
            for index, start in enumerate(range(0, len(plan), size))
            if index not in done_chunks
        ]
        outcome = self._run_chunks(kind, job_id, pending)
        if outcome == "cancelled":
            self._finish(job_id, JobStatus.cancelled)
            return
        if outcome == "stopped":
            return  # the server is shutting down; the job stays running and resumes on the next start
        with Session(self._engine()) as session:
            job = session.get(Job, job_id)
            assert job is not None
            result = task.finish(session=session, job=job)
            session.commit()
        self._finish(job_id, JobStatus.done, result=result)

    def _cancel_requested(self, job_id: int) -> bool:
        with Session(self._engine()) as session:
            return bool(
                session.execute(select(col(Job.cancel_requested)).where(col(Job.id) == job_id)).scalar()
            )

    def _run_chunks(self, kind: str, job_id: int, pending: list[ChunkSpec]) -> str:
        """Run every chunk of `pending`; returns "done", "cancelled" or "stopped" (shutting down)."""
        raise NotImplementedError


class LocalExecutor(Dispatcher):
    """One dispatcher thread in the server process; chunks run in a pool of worker processes."""

    def __init__(self, settings: Settings) -> None:
        super().__init__(settings)
        self._pool: ProcessPoolExecutor | None = None

    def shutdown(self) -> None:
        super().shutdown()
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def _get_pool(self) -> ProcessPoolExecutor:
        if self._pool is None:
            # spawn: workers start clean (no copy of the server's threads, sockets or sessions).
            self._pool = ProcessPoolExecutor(
                max_workers=max(1, self.settings.workers),
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_ignore_interrupts,
            )
        return self._pool

    def _run_chunks(self, kind: str, job_id: int, pending: list[ChunkSpec]) -> str:
        pool = self._get_pool()
        max_in_flight = max(1, self.settings.workers) * 2
        in_flight: set[Future[int]] = set()
        queue = list(reversed(pending))
        stopping = False
        skipped = False  # a chunk that returned without committing (cancelled inside, or already done)
        while queue or in_flight:
            if not stopping and (self._stop.is_set() or self._cancel_requested(job_id)):
                stopping = True
                queue.clear()
            while queue and len(in_flight) < max_in_flight:
                in_flight.add(pool.submit(run_chunk, kind, queue.pop()))
            if not in_flight:
                break
            finished, in_flight = wait(in_flight, timeout=1.0, return_when=FIRST_COMPLETED)
            for future in finished:
                try:
                    skipped |= future.result() == 0
                except BrokenProcessPool:
                    self._pool = None
                    for other in in_flight:
                        other.cancel()
                    raise RuntimeError(
                        "a worker process died (out of memory?); start the job again"
                    ) from None
                except Exception:
                    for other in in_flight:
                        other.cancel()
                    raise
        if stopping:
            return "stopped" if self._stop.is_set() else "cancelled"
        if skipped and self._cancel_requested(job_id):
            return "cancelled"  # the cancel arrived while the last chunks ran and they stopped for it
        return "done"


def make_executor(settings: Settings) -> Executor:
    """The executor the settings ask for: RQ workers with `KNOTS_QUEUE_URL`, else the local pool."""
    if settings.queue_url:
        from app.jobs.rq_executor import RQExecutor

        return RQExecutor(settings)
    return LocalExecutor(settings)


def _describe(exc: BaseException) -> str:
    if isinstance(exc, KnotsError):
        return str(exc)
    text = "".join(traceback.format_exception_only(type(exc), exc)).strip()
    return f"{text} (see the server log for details)"
