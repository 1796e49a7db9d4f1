"""Jobs on RQ workers (`--db postgres` runs): a worker killed with SIGKILL in the middle of an auto-label
chunk loses nothing and duplicates nothing; the chunk runs again on another worker."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest
import redis
from sqlmodel import Session, func, select

from app.config import Settings
from app.db import engine_for, write_session
from app.jobs.rq_executor import RQExecutor
from app.migrate import upgrade_head
from app.models import Job, JobChunk, JobKind, JobStatus
from app.services.ingest import ingest_bundle
from tests.support.bundles import labels_per_pair, make_bundle
from tests.support.servers import REDIS_URL, ServerRun, stop_worker, wait_for

N_PAIRS = 160
CHUNK_PAIRS = 40


def _running_chunk(client: redis.Redis, queue: str) -> tuple[str, int] | None:
    """(rq id, chunk) of a chunk a worker is running now (its heartbeat key exists)."""
    for key in client.scan_iter(match=f"{queue}:beat:*"):
        rq_id = key.decode().split(":beat:", 1)[1]
        return rq_id, int(rq_id.rsplit("-", 2)[1])
    return None


def _committed(url: str, job_id: int, chunk: int) -> bool:
    with Session(engine_for(url)) as session:
        return session.get(JobChunk, (job_id, chunk)) is not None


@pytest.mark.slow
def test_worker_killed_mid_chunk_the_job_completes_with_every_pair_labelled_once(
    server_run: ServerRun, tmp_path: Path
) -> None:
    queue = f"{server_run.name}-kill"  # a queue of this test's own, so it knows which worker runs what
    settings = Settings(data_dir=tmp_path / "data", queue_name=queue, queue_depth=8)
    settings.ensure_dirs()
    url = settings.db_url
    assert url.startswith("postgresql")
    upgrade_head(url)
    with write_session(url) as session:
        survey = ingest_bundle(
            session=session,
            settings=settings,
            path=make_bundle(tmp_path / "bundle", N_PAIRS, manual_every=0, unpaired=0),
        )
        job = Job(kind=JobKind.autolabel, survey_id=survey.id, params={"chunk_pairs": CHUNK_PAIRS})
        session.add(job)
        session.commit()
        survey_id, job_id = survey.id, job.id
    assert job_id is not None
    client = redis.Redis.from_url(REDIS_URL)
    executor = RQExecutor(settings)
    workers = [server_run.start_worker(KNOTS_QUEUE_NAME=queue)]
    killed: list[int] = []
    try:
        executor.start()
        executor.submit(job_id)
        # Kill the only worker while a chunk runs (its heartbeat is there and its row is not); if that
        # chunk committed in the instant before the kill, start another worker and try the next one.
        for _ in range(4):
            wait_for(lambda: _running_chunk(client, queue) is not None, 120, "a worker to start a chunk")
            running = _running_chunk(client, queue)
            assert running is not None
            os.killpg(workers[-1].pid, signal.SIGKILL)
            workers[-1].wait(timeout=30)
            if not _committed(url, job_id, running[1]):
                killed.append(running[1])
                break
            workers.append(server_run.start_worker(KNOTS_QUEUE_NAME=queue))
        assert killed, "every kill landed after a chunk's commit; make the chunks longer"
        with Session(engine_for(url)) as session:
            row = session.get(Job, job_id)
            assert row is not None and row.status == JobStatus.running and row.done < N_PAIRS
        # Nobody runs chunks now: the killed one must wait for the next worker, which finishes the job.
        time.sleep(1)
        assert not _committed(url, job_id, killed[0])
        workers.append(server_run.start_worker(KNOTS_QUEUE_NAME=queue))

        def finished() -> bool:
            with Session(engine_for(url)) as session:
                row = session.get(Job, job_id)
                return row is not None and row.status not in (JobStatus.queued, JobStatus.running)

        wait_for(finished, 90, f"job {job_id} to finish; workers said:\n{server_run.worker_log()}")
    finally:
        executor.shutdown()
        for process in workers:
            stop_worker(process)
    with Session(engine_for(url)) as session:
        row = session.get(Job, job_id)
        assert row is not None
        assert row.status == JobStatus.done, row.error
        assert row.done == row.total == N_PAIRS
        per_pair, pair_ids, outcomes = labels_per_pair(session, survey_id)
        assert set(per_pair) == pair_ids and set(per_pair.values()) == {1}
        assert set(outcomes) == pair_ids and set(outcomes.values()) == {1}
        assert session.exec(
            select(func.count()).select_from(JobChunk).where(JobChunk.job_id == job_id)
        ).one() == N_PAIRS // CHUNK_PAIRS
    # The killed chunk was queued again (a second attempt) and that attempt ran it.
    from rq.job import Job as RQJob
    from rq.serializers import JSONSerializer

    retried = RQJob.fetch(f"{queue}-{job_id}-{killed[0]}-1", connection=client, serializer=JSONSerializer)
    assert retried.return_value() == {"items": CHUNK_PAIRS}
