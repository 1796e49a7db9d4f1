"""kill -9 of a real server while reviewers save boxes and a job runs, then restart: the database is intact,
every acknowledged save is there, and the job resumes to exactly one set of automatic boxes per pair."""

from __future__ import annotations

import sqlite3
import threading
import time
from pathlib import Path

import httpx
import pytest
from sqlmodel import Session, func, select

from app.config import Settings
from app.db import engine_for
from app.models import Box, BoxSource, Job, JobStatus
from app.services.ingest import ingest_bundle
from tests.robustness import live
from tests.support.accounts import bearer, make_user
from tests.support.bundles import make_bundle

N_PAIRS = 160
CHUNK_PAIRS = 2
SAVERS = 4


class Saver(threading.Thread):
    """Draws a box on its own pair, then moves it again and again; remembers every 2xx answer."""

    def __init__(self, base: str, token: str, pair_id: int) -> None:
        super().__init__(daemon=True)
        self.client = httpx.Client(base_url=base, headers=bearer(token), timeout=10)
        self.pair_id = pair_id
        self.acked: dict[int, tuple[int, float]] = {}  # box id -> (version, x0) last acknowledged
        self.stop = threading.Event()

    def run(self) -> None:
        try:
            while not self.stop.is_set():
                made = self.client.post(
                    f"/api/pairs/{self.pair_id}/boxes",
                    json={"modality": "sonar", "cls": "pot", "x0": 1, "y0": 2, "x1": 9, "y1": 20},
                )
                made.raise_for_status()
                box = made.json()
                self.acked[box["id"]] = (box["version"], box["x0"])
                for step in range(5):
                    if self.stop.is_set():
                        return
                    moved = self.client.patch(
                        f"/api/boxes/{box['id']}", json={"version": box["version"], "x0": 2 + step}
                    )
                    moved.raise_for_status()
                    box = moved.json()
                    self.acked[box["id"]] = (box["version"], box["x0"])
        except httpx.HTTPError:
            return  # the server died under us: what was acknowledged so far is what counts


@pytest.mark.slow
def test_kill_during_saves_and_job_loses_nothing(tmp_path: Path) -> None:
    data_dir = tmp_path / "data"
    settings = Settings(data_dir=data_dir, workers=1)
    settings.ensure_dirs()
    token = make_user(settings.db_url, "reviewer", "reviewer")
    engine = engine_for(settings.db_url, immediate=True)
    with Session(engine) as session:
        survey = ingest_bundle(
            session=session,
            settings=settings,
            path=make_bundle(tmp_path / "bundle", N_PAIRS, manual_every=0, unpaired=0),
        )
    port, log = live.free_port(), tmp_path / "server.log"
    base = f"http://127.0.0.1:{port}"
    server = live.start(data_dir, port, log)
    savers: list[Saver] = []
    try:
        live.wait_up(base, server, log)
        api = httpx.Client(base_url=base, headers=bearer(token), timeout=10)
        pair_ids = [p["id"] for p in api.get(f"/api/surveys/{survey.id}/pairs").json()["data"]]
        job_id = api.post(
            "/api/jobs",
            json={"kind": "autolabel", "survey_id": survey.id, "params": {"chunk_pairs": CHUNK_PAIRS}},
        ).json()["id"]
        savers = [Saver(base, token, pair_ids[i]) for i in range(SAVERS)]
        for saver in savers:
            saver.start()
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            acked = sum(len(s.acked) for s in savers)
            if api.get(f"/api/jobs/{job_id}").json()["done"] >= 10 * CHUNK_PAIRS and acked >= 8:
                break
            time.sleep(0.02)
        live.kill(server)
    finally:
        for saver in savers:
            saver.stop.set()
        live.kill(server)
    for saver in savers:
        saver.join(timeout=15)
    acknowledged = {box_id: state for s in savers for box_id, state in s.acked.items()}
    assert len(acknowledged) >= 8, "too few saves before the kill"

    db_path = settings.db_url.removeprefix("sqlite:///")
    with sqlite3.connect(db_path) as conn:
        assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    with Session(engine) as session:
        assert session.get(Job, job_id).status == JobStatus.running, "the job ended before the kill"  # type: ignore[union-attr]
        for box_id, (version, x0) in acknowledged.items():
            box = session.get(Box, box_id)
            assert box is not None, f"box {box_id} was acknowledged but is gone"
            # The last answer seen may be older than the last commit (the kill can land in between).
            assert box.version >= version and (box.version > version or box.x0 == x0), (box_id, box, version)
        manual_before = {
            b.id: (b.version, b.x0)
            for b in session.exec(select(Box).where(Box.source == BoxSource.manual)).all()
        }

    server = live.start(data_dir, port, log)
    try:
        live.wait_up(base, server, log)
        api = httpx.Client(base_url=base, headers=bearer(token), timeout=10)
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline:
            job = api.get(f"/api/jobs/{job_id}").json()
            if job["status"] in ("done", "failed", "cancelled"):
                break
            time.sleep(0.2)
    finally:
        live.kill(server, 15)
    assert job["status"] == "done" and job["done"] == N_PAIRS, (job, log.read_text()[-3000:])
    with Session(engine) as session:
        duplicated = session.exec(
            select(Box.pair_id, Box.optical_box_id, func.count())
            .where(Box.source == BoxSource.auto)
            .group_by(Box.pair_id, Box.optical_box_id)
            .having(func.count() > 1)
        ).all()
        assert duplicated == []
        manual_after = {
            b.id: (b.version, b.x0)
            for b in session.exec(select(Box).where(Box.source == BoxSource.manual)).all()
        }
    assert manual_after == manual_before  # the resumed job never touched a manual box
