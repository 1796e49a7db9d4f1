"""The distributed executor: a job's chunks queued on Redis (RQ) and run by `knots worker` processes on any
machine that reaches the database, the queue and the data directory.

The Job table stays the truth, exactly as with `LocalExecutor`: the dispatcher (in `knots serve`) plans and
prepares a job, queues at most `queue_depth` of its chunks at a time, and counts a chunk done only when its
`job_chunk` row is committed (by whichever worker ran it: the row's primary key lets one commit of a chunk
through and rolls any second one back whole). Progress, cancel and the server-sent events read the job row.

A worker that dies (SIGKILL, out of memory, a lost machine) stops refreshing the chunk's heartbeat key
(`<queue>:beat:<rq job id>`, refreshed every `BEAT_S`, expiring after `BEAT_TTL_S`); the dispatcher then
queues the chunk again under a new attempt id, up to `MAX_ATTEMPTS`. A chunk that raises ends the job
`failed` with its message, as in the local pool. Jobs on the queue are JSON (RQ's JSONSerializer): the
worker unpickles nothing it reads from Redis.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlmodel import Session, col

from app.config import Settings
from app.core.errors import KnotsError
from app.jobs.base import ChunkSpec
from app.jobs.runner import Dispatcher, _describe, run_chunk
from app.models import JobChunk

log = logging.getLogger("knots.jobs")

# The chunk function the workers run, by import path (JSON jobs name their function).
CHUNK_FUNCTION = "app.jobs.rq_executor.run_queued_chunk"
BEAT_S = 1.0
BEAT_TTL_S = 5
MAX_ATTEMPTS = 5
# The dispatcher's longest wait between looks at its chunks: a finished chunk wakes it at once (`done_key`),
# so this only bounds how late it sees a cancel, a chunk's error or a dead worker.
POLL_S = 0.5
# A chunk's own limit in RQ; the heartbeat, not this, tells a dead worker (training chunks run long).
CHUNK_TIMEOUT_S = 24 * 3600
RESULT_TTL_S = 3600
FAILURE_TTL_S = 24 * 3600


class QueueError(KnotsError):
    """The Redis queue cannot be reached."""


def connect(url: str) -> Any:
    """A Redis client for `url`, checked with a PING (a clear error instead of a hang later)."""
    import redis

    client = redis.Redis.from_url(url, socket_connect_timeout=5, health_check_interval=30)
    try:
        client.ping()
    except redis.RedisError as exc:
        raise QueueError(
            f"the job queue at {url} does not answer ({exc}); start Redis there or fix KNOTS_QUEUE_URL"
        ) from None
    return client


def make_queue(settings: Settings, connection: Any) -> Any:
    from rq import Queue
    from rq.serializers import JSONSerializer

    return Queue(settings.queue_name, connection=connection, serializer=JSONSerializer)


def done_key(queue_name: str, job_id: int) -> str:
    """The list a worker pushes a chunk's number to when it has run it: the dispatcher waits on it (at most
    `POLL_S`) instead of sleeping, so the next step starts as soon as a chunk commits."""
    return f"{queue_name}:done:{job_id}"


def beat_key(queue_name: str, rq_id: str) -> str:
    return f"{queue_name}:beat:{rq_id}"


class RQExecutor(Dispatcher):
    """The dispatcher of `app.jobs.runner` with chunks on a Redis queue instead of a local process pool."""

    def __init__(self, settings: Settings) -> None:
        super().__init__(settings)
        assert settings.queue_url, "RQExecutor needs KNOTS_QUEUE_URL"
        self.redis = connect(settings.queue_url)
        self.queue = make_queue(settings, self.redis)
        self.prefix = settings.queue_name
        # rq id -> when it was first seen started without a heartbeat (a worker that just took it has
        # not written its first beat yet; one that died never will).
        self._silent_since: dict[str, float] = {}

    # --- the chunk's queue entries -------------------------------------------------------------
    def _attempts_key(self, job_id: int) -> str:
        return f"{self.prefix}:attempts:{job_id}"

    def _rq_id(self, spec: ChunkSpec, attempt: int) -> str:
        return f"{self.prefix}-{spec.job_id}-{spec.chunk}-{attempt}"

    def _enqueue(self, kind: str, spec: ChunkSpec, attempt: int) -> str:
        rq_id = self._rq_id(spec, attempt)
        self.redis.hset(self._attempts_key(spec.job_id), str(spec.chunk), attempt)
        self.queue.enqueue(
            CHUNK_FUNCTION,
            kind,
            asdict(spec),
            self.prefix,
            job_id=rq_id,
            job_timeout=CHUNK_TIMEOUT_S,
            result_ttl=RESULT_TTL_S,
            failure_ttl=FAILURE_TTL_S,
            description=f"{kind} job {spec.job_id} chunk {spec.chunk} (attempt {attempt})",
        )
        return rq_id

    def _states(self, rq_ids: list[str]) -> list[str]:
        """Each entry's state: waiting, running, finished, error:<message> or dead."""
        from rq.job import Job as RQJob
        from rq.job import JobStatus as RQStatus
        from rq.serializers import JSONSerializer

        pipe = self.redis.pipeline()
        for rq_id in rq_ids:
            pipe.exists(beat_key(self.prefix, rq_id))
        beats = pipe.execute()
        jobs = RQJob.fetch_many(rq_ids, connection=self.redis, serializer=JSONSerializer)
        states: list[str] = []
        now = time.monotonic()
        for rq_id, beat, rq_job in zip(rq_ids, beats, jobs, strict=True):
            status = rq_job.get_status(refresh=False) if rq_job is not None else None
            if beat:
                self._silent_since.pop(rq_id, None)
                states.append("running")
            elif rq_job is None:
                states.append("dead")  # Redis lost it (restarted without persistence)
            elif status in (RQStatus.QUEUED, RQStatus.DEFERRED, RQStatus.SCHEDULED):
                states.append("waiting")
            elif status == RQStatus.FINISHED:
                result = rq_job.return_value() or {}
                error = result.get("error") if isinstance(result, dict) else None
                states.append(f"error:{error}" if error else "finished")
            elif status == RQStatus.STARTED:
                first = self._silent_since.setdefault(rq_id, now)
                states.append("dead" if now - first > BEAT_TTL_S else "running")
            else:  # failed (the worker's work horse died), stopped, cancelled
                states.append("dead")
        return states

    def _committed(self, job_id: int, chunks: list[int]) -> set[int]:
        with Session(self._engine()) as session:
            return set(
                session.execute(
                    select(col(JobChunk.chunk)).where(
                        col(JobChunk.job_id) == job_id, col(JobChunk.chunk).in_(chunks)
                    )
                ).scalars()
            )

    def _drop_waiting(self, in_flight: dict[int, tuple[ChunkSpec, str, int]]) -> None:
        """Take the chunks no worker has started off the queue (cancel, or the job failed)."""
        states = self._states([rq_id for _, rq_id, _ in in_flight.values()])
        for (chunk, (_, rq_id, _)), state in zip(list(in_flight.items()), states, strict=True):
            if state == "waiting":
                self.queue.remove(rq_id)
                del in_flight[chunk]

    # --- the dispatcher's part ---------------------------------------------------------------
    def _run_chunks(self, kind: str, job_id: int, pending: list[ChunkSpec]) -> str:
        waiting = deque(pending)
        # chunk -> (spec, rq id, attempt)
        in_flight: dict[int, tuple[ChunkSpec, str, int]] = {}
        attempts = {int(k): int(v) for k, v in self.redis.hgetall(self._attempts_key(job_id)).items()}
        cancelling = False
        try:
            while waiting or in_flight:
                if self._stop.is_set():
                    # Shutting down: the workers go on with what is queued; on the next start the job
                    # is resumed and the chunks still queued or running are taken over, not queued twice.
                    return "stopped"
                if not cancelling and self._cancel_requested(job_id):
                    cancelling = True
                    waiting.clear()
                    self._drop_waiting(in_flight)
                while waiting and len(in_flight) < self.settings.queue_depth:
                    spec = waiting.popleft()
                    in_flight[spec.chunk] = self._adopt_or_enqueue(kind, spec, attempts.get(spec.chunk))
                if not in_flight:
                    break
                # A worker's push ends the wait early; the states below are read either way.
                self.redis.blpop([done_key(self.prefix, job_id)], timeout=POLL_S)
                self.redis.delete(done_key(self.prefix, job_id))
                chunks = list(in_flight)
                # Queue states first, rows second: a chunk that finished before we looked has its row.
                states = self._states([in_flight[chunk][1] for chunk in chunks])
                committed = self._committed(job_id, chunks)
                for chunk, state in zip(chunks, states, strict=True):
                    spec, rq_id, attempt = in_flight[chunk]
                    if chunk in committed:
                        del in_flight[chunk]
                    elif state.startswith("error:"):
                        del in_flight[chunk]
                        self._drop_waiting(in_flight)
                        raise ChunkFailed(state.removeprefix("error:"))
                    elif state in ("dead", "finished") and cancelling:
                        del in_flight[chunk]  # it stopped for the cancel, or died: nothing to run again
                    elif state in ("dead", "finished"):
                        # Died, or skipped without committing (it ran while the job was not running).
                        if attempt + 1 >= MAX_ATTEMPTS:
                            self._drop_waiting(in_flight)
                            raise RuntimeError(
                                f"chunk {chunk} was started {MAX_ATTEMPTS} times and never committed "
                                "(workers dying on it: out of memory?); see the workers' logs"
                            )
                        log.warning("job %s chunk %s %s (%s); queueing it again", job_id, chunk, state, rq_id)
                        new_rq_id = self._enqueue(kind, spec, attempt + 1)
                        in_flight[chunk] = (spec, new_rq_id, attempt + 1)
                        self._silent_since.pop(rq_id, None)
            return "cancelled" if cancelling else "done"
        finally:
            self.redis.delete(done_key(self.prefix, job_id))
            if not self._stop.is_set():
                self.redis.delete(self._attempts_key(job_id))

    def _adopt_or_enqueue(
        self, kind: str, spec: ChunkSpec, attempt: int | None
    ) -> tuple[ChunkSpec, str, int]:
        """Queue a chunk, or take over its entry from an earlier run of the dispatcher if it is still
        queued or running (a resume must not queue a chunk twice)."""
        if attempt is not None:
            rq_id = self._rq_id(spec, attempt)
            if self._states([rq_id])[0] in ("waiting", "running"):
                return spec, rq_id, attempt
            attempt += 1
        else:
            attempt = 0
        return spec, self._enqueue(kind, spec, attempt), attempt


class ChunkFailed(KnotsError):
    """A chunk raised in a worker; its message (as the local pool reports it) fails the job."""


# --- the worker's part ---------------------------------------------------------------------------
_WORKER_PATHS: dict[str, Any] = {}


def configure_worker(*, db_url: str | None, data_dir: Path | None) -> None:
    """Where this worker finds the database and the data directory, when they differ from the server's
    (another mount point on another machine); by default each chunk's spec says."""
    _WORKER_PATHS.clear()
    if db_url:
        _WORKER_PATHS["db_url"] = db_url
    if data_dir is not None:
        _WORKER_PATHS["data_dir"] = str(data_dir.resolve())


def _beat(connection: Any, key: str, stop: threading.Event) -> None:
    while True:
        try:
            connection.set(key, "1", ex=BEAT_TTL_S)
        except Exception:  # a lost beat only makes the dispatcher queue the chunk again
            log.warning("could not refresh the heartbeat %s", key)
        if stop.wait(BEAT_S):
            return


def run_queued_chunk(kind: str, spec: dict[str, Any], queue_name: str) -> dict[str, Any]:
    """What `knots worker` runs for each queue entry: the chunk, with a heartbeat while it runs."""
    from rq import get_current_job

    current = get_current_job()
    key = beat_key(queue_name, current.id) if current is not None else None
    stop = threading.Event()
    beat = None
    if current is not None and key is not None:
        current.connection.set(key, "1", ex=BEAT_TTL_S)
        beat = threading.Thread(target=_beat, args=(current.connection, key, stop), daemon=True)
        beat.start()
    try:
        chunk = replace(ChunkSpec(**spec), **_WORKER_PATHS)
        return {"items": run_chunk(kind, chunk)}
    except Exception as exc:
        log.exception("%s job %s chunk %s failed", kind, spec.get("job_id"), spec.get("chunk"))
        return {"error": _describe(exc)}
    finally:
        stop.set()
        if beat is not None:
            beat.join(timeout=5)
        if current is not None and key is not None:
            current.connection.delete(key)
            try:
                done = done_key(queue_name, int(spec["job_id"]))
                current.connection.rpush(done, int(spec["chunk"]))
                current.connection.expire(done, RESULT_TTL_S)
            except Exception:  # a lost signal only makes the dispatcher wait its poll interval
                log.warning("could not signal the end of %s", current.id)


def run_worker(settings: Settings, *, burst: bool = False, name: str | None = None) -> None:
    """`knots worker`: take chunks off the queue until stopped (SIGTERM or Ctrl+C let the running chunk
    commit first), in this process (no fork per chunk: imports, engines and connections stay warm)."""
    import importlib

    from rq.serializers import JSONSerializer
    from rq.worker import SimpleWorker

    from app.jobs.tasks import TASKS

    assert settings.queue_url
    connection = connect(settings.queue_url)
    for module in TASKS.values():
        importlib.import_module(module)  # import once, not in the first chunk of each kind
    worker = SimpleWorker(
        [make_queue(settings, connection)], connection=connection, serializer=JSONSerializer, name=name
    )
    worker.work(burst=burst, logging_level="WARNING", with_scheduler=False)
