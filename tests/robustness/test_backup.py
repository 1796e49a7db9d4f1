"""`knots backup` while a server is saving edits, then `knots restore` into a fresh data directory."""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest
from sqlmodel import Session, select

from app.config import Settings
from app.db import engine_for
from app.image_store import ImageStore
from app.models import Box, BoxSource, SonarFrame
from app.services.ingest import ingest_bundle
from tests.robustness import live
from tests.support.accounts import bearer, make_user
from tests.support.bundles import make_bundle

ROOT = Path(__file__).resolve().parents[2]


def knots(data_dir: Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = os.environ | {"KNOTS_DATA_DIR": str(data_dir)}
    return subprocess.run(
        [sys.executable, "-m", "app.cli", *args],
        env=env,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.mark.slow
def test_backup_while_serving_then_restore(tmp_path: Path) -> None:
    data_dir = tmp_path / "data"
    settings = Settings(data_dir=data_dir, workers=1)
    settings.ensure_dirs()
    token = make_user(settings.db_url, "reviewer", "reviewer")
    with Session(engine_for(settings.db_url)) as session:
        survey = ingest_bundle(session=session, settings=settings, path=make_bundle(tmp_path / "bundle", 8))
    port, log = live.free_port(), tmp_path / "server.log"
    base = f"http://127.0.0.1:{port}"
    server = live.start(data_dir, port, log)
    stop, saved = threading.Event(), []
    try:
        live.wait_up(base, server, log)
        api = httpx.Client(base_url=base, headers=bearer(token), timeout=10)
        pair_id = api.get(f"/api/surveys/{survey.id}/pairs").json()["data"][0]["id"]

        def keep_saving() -> None:
            while not stop.is_set():
                made = api.post(
                    f"/api/pairs/{pair_id}/boxes",
                    json={"modality": "sonar", "cls": "pot", "x0": 1, "y0": 2, "x1": 9, "y1": 20},
                )
                if made.status_code == 201:
                    saved.append(made.json()["id"])

        writer = threading.Thread(target=keep_saving, daemon=True)
        writer.start()
        deadline = time.monotonic() + 60
        while len(saved) < 5 and time.monotonic() < deadline:
            time.sleep(0.01)
        result = knots(data_dir, "backup", str(tmp_path / "backup"))
        stop.set()
        writer.join(10)
    finally:
        stop.set()
        live.kill(server, 15)
    assert result.returncode == 0, result.stderr
    assert "backed up" in result.stdout
    with sqlite3.connect(tmp_path / "backup" / "knots.db") as conn:
        assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        n_backed = conn.execute(
            "SELECT count(*) FROM box WHERE source = 'manual' AND id >= ?", (min(saved),)
        ).fetchone()[0]
    assert n_backed >= 5  # the edits made before the backup started are in it

    again = knots(tmp_path / "restored", "restore", str(tmp_path / "backup"))
    assert again.returncode == 0, again.stderr
    refused = knots(tmp_path / "restored", "restore", str(tmp_path / "backup"))
    assert refused.returncode == 2 and "--force" in refused.stderr
    restored = Settings(data_dir=tmp_path / "restored")
    with Session(engine_for(restored.db_url)) as session:
        frames = session.exec(select(SonarFrame)).all()
        store = ImageStore(restored.store_dir)
        assert frames and all(store.path(f.sha256, f.ext).is_file() for f in frames)
        manual = session.exec(select(Box).where(Box.source == BoxSource.manual)).all()
        assert len([b for b in manual if b.id >= min(saved)]) == n_backed


def test_backup_refuses_an_existing_folder_and_restore_a_non_backup(tmp_path: Path) -> None:
    make_user(Settings(data_dir=tmp_path / "data").db_url, "someone", "viewer")
    (tmp_path / "taken").mkdir()
    taken = knots(tmp_path / "data", "backup", str(tmp_path / "taken"))
    assert taken.returncode == 2 and "already exists" in taken.stderr
    bogus = knots(tmp_path / "other", "restore", str(tmp_path / "taken"))
    assert bogus.returncode == 2 and "not a backup folder" in bogus.stderr
