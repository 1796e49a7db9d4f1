"""Kill -9 the real server in the middle of an auto-label job, start it again: the job resumes and finishes
with exactly one set of automatic boxes per pair."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import httpx
import pytest
from sqlmodel import Session, func, select

from app.config import Settings
from app.db import engine_for
from app.migrate import upgrade_head
from app.models import Job, JobChunk, JobStatus
from app.services.ingest import ingest_bundle
from tests.robustness import live
from tests.support.bundles import labels_per_pair, make_bundle

N_PAIRS = 240
CHUNK_PAIRS = 2


@pytest.mark.slow
def test_killed_server_resumes_job_without_duplicates(tmp_path: Path) -> None:
    data_dir = tmp_path / "data"
    settings = Settings(data_dir=data_dir, workers=1)
    settings.ensure_dirs()
    upgrade_head(settings.db_url)
    engine = engine_for(settings.db_url, immediate=True)
    with Session(engine) as session:
        survey = ingest_bundle(
            session=session,
            settings=settings,
            path=make_bundle(tmp_path / "bundle", N_PAIRS, manual_every=0, unpaired=0),
        )
        survey_id = survey.id
    port, log = live.free_port(), tmp_path / "server.log"
    base = f"http://127.0.0.1:{port}"
    server = live.start(data_dir, port, log, "--no-auth")  # tests/auth covers signing in
    try:
        live.wait_up(base, server, log)
        body = {"kind": "autolabel", "survey_id": survey_id, "params": {"chunk_pairs": CHUNK_PAIRS}}
        job_id = httpx.post(f"{base}/api/jobs", json=body, headers=live.LOCAL_WRITE).json()["id"]
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            job = httpx.get(f"{base}/api/jobs/{job_id}").json()
            if job["done"] >= 10 * CHUNK_PAIRS:
                break
            time.sleep(0.02)
        os.killpg(server.pid, signal.SIGKILL)
        server.wait()
    finally:
        if server.poll() is None:
            os.killpg(server.pid, signal.SIGKILL)
    with Session(engine) as session:
        job_row = session.get(Job, job_id)
        assert job_row is not None
        done_at_kill = job_row.done
        assert job_row.status == JobStatus.running, "the job finished before the kill; make it longer"
        assert 0 < done_at_kill < N_PAIRS

    server = live.start(data_dir, port, log, "--no-auth")  # tests/auth covers signing in
    try:
        live.wait_up(base, server, log)
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline:
            job = httpx.get(f"{base}/api/jobs/{job_id}").json()
            if job["status"] in ("done", "failed", "cancelled"):
                break
            time.sleep(0.2)
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=30)
    assert job["status"] == "done", (job, log.read_text()[-3000:])
    assert job["done"] == job["total"] == N_PAIRS
    with Session(engine) as session:
        job_row = session.get(Job, job_id)
        assert job_row is not None and job_row.run_start_done >= done_at_kill  # resumed, not restarted
        per_pair, pair_ids, outcomes = labels_per_pair(session, survey_id)
        assert set(per_pair) == pair_ids and set(per_pair.values()) == {1}
        assert set(outcomes.values()) == {1}
        n_chunks = session.exec(
            select(func.count()).select_from(JobChunk).where(JobChunk.job_id == job_id)
        ).one()
        assert n_chunks == N_PAIRS // CHUNK_PAIRS
