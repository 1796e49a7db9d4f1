"""Consistent backups while the server runs (SQLite online backup + the image store) and restore."""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from app.config import Settings
from app.core.errors import InputError
from app.image_store import ImageStore

MANIFEST = "manifest.json"
DB_NAME = "knots.db"
FOLDERS = ("store", "models")


@dataclass(frozen=True)
class BackupReport:
    path: Path
    db_bytes: int
    files: int
    file_bytes: int


def _db_path(settings: Settings) -> Path:
    url = settings.db_url
    if not url.startswith("sqlite:///"):
        raise InputError(
            f"backup handles SQLite databases only, not {url.split(':')[0]}", field="database_url"
        )
    return Path(url.removeprefix("sqlite:///"))


def _sqlite_copy(source: Path, target: Path) -> None:
    """Copy a live database page by page (SQLite's online backup: a consistent snapshot, writers go on)."""
    src = sqlite3.connect(f"file:{source}?mode=ro", uri=True, timeout=30)
    dst = sqlite3.connect(target)
    try:
        src.backup(dst, pages=4096)
        dst.execute("PRAGMA journal_mode=DELETE")
        status = dst.execute("PRAGMA integrity_check").fetchone()[0]
        if status != "ok":
            raise InputError(f"the copied database fails its integrity check: {status}", file=str(target))
    finally:
        dst.close()
        src.close()


def _link_or_copy(source: Path, target: Path) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        # Store files are immutable (named by their hash), so a hard link is a safe copy.
        os.link(source, target)
    except OSError:
        shutil.copy2(source, target)


def _copy_tree(source: Path, target: Path) -> tuple[int, int]:
    files = size = 0
    if not source.is_dir():
        return 0, 0
    for path in sorted(source.rglob("*")):
        if path.is_file() and not path.is_symlink() and not path.name.startswith("."):
            _link_or_copy(path, target / path.relative_to(source))
            files += 1
            size += path.stat().st_size
    return files, size


def _referenced_files(db: Path) -> list[tuple[str, str]]:
    with sqlite3.connect(db) as conn:
        rows = conn.execute("SELECT sha256, ext FROM sonar_frame UNION SELECT sha256, ext FROM optical_frame")
        return [(str(a), str(b)) for a, b in rows]


def backup(*, settings: Settings, out: Path) -> BackupReport:
    """Write `out/` (knots.db, store/, models/, manifest.json); built beside it, then renamed into place."""
    out = Path(out)
    if out.exists():
        raise InputError("already exists; choose a new backup folder", file=str(out))
    db = _db_path(settings)
    if not db.is_file():
        raise InputError("no database to back up here; check KNOTS_DATA_DIR", file=str(db))
    partial = out.with_name(f".{out.name}.partial")
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir(parents=True)
    try:
        # The database first: every frame it references is already in the store, which only grows
        # while surveys are added (a survey deleted meanwhile is caught by the check below).
        _sqlite_copy(db, partial / DB_NAME)
        files = size = 0
        for folder in FOLDERS:
            n, b = _copy_tree(settings.data_dir / folder, partial / folder)
            files, size = files + n, size + b
        store = ImageStore(partial / "store")
        missing = [
            f"{sha}{ext}"
            for sha, ext in _referenced_files(partial / DB_NAME)
            if not store.path(sha, ext).is_file()
        ]
        if missing:
            raise InputError(
                f"{len(missing)} frames are missing from the store (first: {missing[0]}); a survey "
                "was probably deleted during the backup: run it again",
                file=str(out),
            )
        manifest = {
            "created_at": datetime.now(UTC).isoformat(),
            "db": DB_NAME,
            "files": files,
            "file_bytes": size,
            "db_bytes": (partial / DB_NAME).stat().st_size,
        }
        (partial / MANIFEST).write_text(json.dumps(manifest, indent=2))
        os.replace(partial, out)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    return BackupReport(out, int(manifest["db_bytes"]), files, size)  # type: ignore[call-overload]


def restore(*, settings: Settings, source: Path, force: bool = False) -> BackupReport:
    """Bring a backup folder back into the data directory (stop the server first)."""
    source = Path(source)
    if not (source / MANIFEST).is_file() or not (source / DB_NAME).is_file():
        raise InputError(f"not a backup folder (needs {MANIFEST} and {DB_NAME})", file=str(source))
    db = _db_path(settings)
    if db.exists() and not force:
        raise InputError(
            "a database is already here; pass --force to replace it (stop the server first)", file=str(db)
        )
    settings.ensure_dirs()
    staged = db.with_name(f".{db.name}.restoring")
    staged.unlink(missing_ok=True)
    try:
        _sqlite_copy(source / DB_NAME, staged)
        files = size = 0
        for folder in FOLDERS:
            n, b = _copy_tree(source / folder, settings.data_dir / folder)
            files, size = files + n, size + b
        # The old write-ahead log belongs to the old database: it must not be replayed into this one.
        for suffix in ("-wal", "-shm"):
            Path(f"{db}{suffix}").unlink(missing_ok=True)
        os.replace(staged, db)
    except BaseException:
        staged.unlink(missing_ok=True)
        raise
    return BackupReport(db, db.stat().st_size, files, size)
