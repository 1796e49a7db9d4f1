"""Database engines and sessions for SQLite (the default) and PostgreSQL.

Callers never see the engine: they read through `get_engine()` / `engine_for(url)` sessions and write
through `write_session()` (or the write engine it uses, `get_engine(write=True)` /
`engine_for(url, immediate=True)`). A write transaction takes the database's write lock up front, so a
read-then-write transaction never works on a stale read:

- SQLite: `BEGIN IMMEDIATE`, with writers of one process queued on a thread lock and writers of every
  process on an flock next to the database file (set up once here with WAL, foreign keys and the busy
  timeout);
- PostgreSQL: its own transaction (READ COMMITTED) whose first statement takes a transaction-scoped
  advisory lock, `pg_advisory_xact_lock`, released by COMMIT or ROLLBACK or when the connection dies;
  readers never wait for it. Rows that several processes claim (a job to start) are also locked with
  `SELECT ... FOR UPDATE SKIP LOCKED` where they are claimed (`app.jobs.rq_executor`), which SQLite's
  compiler leaves out (its write lock already covers the whole database).
"""

from __future__ import annotations

import fcntl
import os
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path
from typing import Any

from sqlalchemy import event, make_url
from sqlalchemy.engine import Engine
from sqlmodel import Session, create_engine

from app.config import get_settings


def _sqlite_pragmas(busy_timeout_ms: int) -> Any:
    def on_connect(dbapi_connection: Any, _record: Any) -> None:
        cursor = dbapi_connection.cursor()
        # WAL lets readers run beside the one writer; NORMAL is crash-safe in WAL mode.
        cursor.execute("PRAGMA journal_mode=WAL")
        cursor.execute("PRAGMA synchronous=NORMAL")
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.execute(f"PRAGMA busy_timeout={int(busy_timeout_ms)}")
        cursor.execute("PRAGMA temp_store=MEMORY")
        cursor.close()

    return on_connect


_WRITE_LOCKS: dict[str, threading.Lock] = {}
_WRITE_LOCKS_GUARD = threading.Lock()
# How often a writer waiting for another process's write lock tries again.
FILE_LOCK_POLL_S = 0.0005


def _write_lock(url: str) -> threading.Lock:
    """The process's lock for writers to `url`, shared by every immediate engine on it."""
    with _WRITE_LOCKS_GUARD:
        return _WRITE_LOCKS.setdefault(url, threading.Lock())


def lock_file_path(url: str) -> Path | None:
    """`<database file>.writelock` for a file-backed SQLite URL; None for memory or other databases."""
    parsed = make_url(url)
    if not parsed.drivername.startswith("sqlite"):
        return None
    database = parsed.database or ""
    if not database or database == ":memory:" or database.startswith("file:") or "mode=memory" in url:
        return None
    return Path(database).resolve().with_name(Path(database).name + ".writelock")


class FileWriteLock:
    """An exclusive flock on a file next to the database: writers of every process queue on it.

    flock belongs to an open file, so one file per path and process is shared by its threads; the
    thread lock (held first, released last) lets only one thread of the process touch it at a time.
    Python's flock blocks without a timeout, so the lock is polled non-blocking in short steps. A
    poller waits at most 0.5 ms after a release, while the process that released can take the lock
    again within microseconds; so a waiter also holds a shared lock on `<lock file>.wait`, and a
    writer that finds someone waiting there lets them go first (two poll steps) before trying.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.wait_path = path.with_name(path.name + ".wait")
        self._fds: tuple[int, int] | None = None
        self._pid = 0

    def _files(self) -> tuple[int, int]:
        if self._fds is None or self._pid != os.getpid():
            # A forked child must not share its parent's open files (and so their locks).
            self.path.parent.mkdir(parents=True, exist_ok=True)
            flags = os.O_RDWR | os.O_CREAT | os.O_CLOEXEC
            self._fds = (os.open(self.path, flags, 0o644), os.open(self.wait_path, flags, 0o644))
            self._pid = os.getpid()
        return self._fds

    @staticmethod
    def _try(fd: int, operation: int) -> bool:
        try:
            fcntl.flock(fd, operation | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        return True

    def acquire(self, timeout_s: float) -> bool:
        fd, wait_fd = self._files()
        if self._try(wait_fd, fcntl.LOCK_EX):
            fcntl.flock(wait_fd, fcntl.LOCK_UN)  # nobody waits: try at once
            if self._try(fd, fcntl.LOCK_EX):
                return True
        else:
            time.sleep(2 * FILE_LOCK_POLL_S)  # another process waits: its turn first
        deadline = time.monotonic() + timeout_s
        waiting = self._try(wait_fd, fcntl.LOCK_SH)
        try:
            while True:
                if self._try(fd, fcntl.LOCK_EX):
                    return True
                if time.monotonic() >= deadline:
                    return False
                time.sleep(FILE_LOCK_POLL_S)
        finally:
            if waiting:
                fcntl.flock(wait_fd, fcntl.LOCK_UN)

    def release(self) -> None:
        if self._fds is not None and self._pid == os.getpid():
            fcntl.flock(self._fds[0], fcntl.LOCK_UN)


_FILE_LOCKS: dict[Path, FileWriteLock] = {}


def _file_lock(url: str) -> FileWriteLock | None:
    path = lock_file_path(url)
    if path is None:
        return None
    with _WRITE_LOCKS_GUARD:
        return _FILE_LOCKS.setdefault(path, FileWriteLock(path))


def _serialise_writers(engine: Engine, url: str, wait_s: float) -> None:
    """Queue writers on locks held from BEGIN IMMEDIATE to COMMIT or ROLLBACK.

    SQLite's busy handler retries a blocked writer after sleeps growing to 100 ms, so under a
    steady stream of saves an unlucky request waits many rounds while others slip in. Threads of
    one process instead wait on a lock that wakes the next one as soon as the writer commits, and
    the thread holding it then takes an flock on `<db>.writelock` that writers of the other processes
    (other web workers, job workers) take too, polled every 0.5 ms. SQLite's own lock is then free
    whenever a writer gets there, and busy_timeout only covers writers that use neither lock.
    """
    lock = _write_lock(url)
    file_lock = _file_lock(url)
    # Connection -> whether it holds the file lock too (a timed-out wait proceeds without it).
    holders: dict[int, bool] = {}
    dialect = engine.dialect
    plain_commit, plain_rollback = dialect.do_commit, dialect.do_rollback

    def raw(dbapi_connection: Any) -> Any:
        # The pool hands its proxy to do_rollback on reset; the lock is keyed by the real connection.
        return getattr(dbapi_connection, "dbapi_connection", dbapi_connection)

    def release_key(key: int) -> None:
        has_file_lock = holders.pop(key)
        try:
            # The file lock first: the next thread of this process must not find it still held by us.
            if has_file_lock and file_lock is not None:
                file_lock.release()
        finally:
            lock.release()

    def release(dbapi_connection: Any) -> None:
        key = id(raw(dbapi_connection))
        if key in holders:
            release_key(key)

    def begin(connection: Any) -> None:
        key = id(raw(connection.connection.dbapi_connection))
        deadline = time.monotonic() + wait_s
        # A timeout, not a deadlock, if one thread ever nests two write transactions.
        acquired = key not in holders and lock.acquire(timeout=wait_s)
        if acquired:
            holders[key] = False
        try:
            if acquired and file_lock is not None:
                holders[key] = file_lock.acquire(max(0.0, deadline - time.monotonic()))
            connection.exec_driver_sql("BEGIN IMMEDIATE")
        except BaseException:
            if acquired:
                release_key(key)
            raise

    def do_commit(dbapi_connection: Any) -> None:
        try:
            plain_commit(dbapi_connection)
        finally:
            release(dbapi_connection)

    def do_rollback(dbapi_connection: Any) -> None:
        try:
            plain_rollback(dbapi_connection)
        finally:
            release(dbapi_connection)

    dialect.do_commit = do_commit  # type: ignore[method-assign]
    dialect.do_rollback = do_rollback  # type: ignore[method-assign]
    event.listen(engine, "begin", begin)
    # A connection dropped mid-transaction (closed or invalidated) must not keep the lock.
    event.listen(engine, "close", lambda dbapi_connection, _record: release(dbapi_connection))
    event.listen(engine, "invalidate", lambda dbapi_connection, _record, _exc: release(dbapi_connection))


def is_sqlite(url: str) -> bool:
    return make_url(url).drivername.startswith("sqlite")


# The advisory lock key of KnOTS writers (any 64-bit number; the same in every process).
PG_WRITE_LOCK_KEY = 0x4B6E4F5453  # "KnOTS"


def _postgres_engine(url: str, busy_timeout_ms: int, immediate: bool) -> Engine:
    engine = create_engine(
        url,
        pool_pre_ping=True,
        pool_size=4,
        # As on SQLite, never wait for a pooled connection (the event loop opens read sessions).
        max_overflow=-1,
        connect_args={"application_name": "knots"},
    )
    if immediate:
        # A writer waits for the lock at most the busy timeout, then fails with a lock timeout.
        take_lock = (
            f"SELECT set_config('lock_timeout', '{int(busy_timeout_ms)}ms', true), "
            f"pg_advisory_xact_lock({PG_WRITE_LOCK_KEY})"
        )
        event.listen(engine, "begin", lambda connection: connection.exec_driver_sql(take_lock))
    return engine


@lru_cache(maxsize=16)
def engine_for(url: str, busy_timeout_ms: int = 30_000, *, immediate: bool = False) -> Engine:
    """One engine per database URL, kind and process (job workers open their own).

    `immediate` engines start every transaction with BEGIN IMMEDIATE: a writer that reads first
    then takes the write lock up front and waits its turn (busy_timeout) instead of failing when
    another writer committed in between, which is what SQLite does to a deferred transaction.
    """
    if not is_sqlite(url):
        return _postgres_engine(url, busy_timeout_ms, immediate)
    engine = create_engine(
        url,
        connect_args={"check_same_thread": False, "timeout": busy_timeout_ms / 1000},
        pool_size=16,
        # Never wait for a pooled connection: the event loop opens read sessions (app.web.deps), and
        # a loop blocked on a checkout could not close the sessions that would free one.
        max_overflow=-1,
    )
    pragmas = _sqlite_pragmas(busy_timeout_ms)

    def on_connect(dbapi_connection: Any, record: Any) -> None:
        pragmas(dbapi_connection, record)
        # Let SQLAlchemy's "begin" event issue BEGIN rather than the driver's own guesswork.
        dbapi_connection.isolation_level = None

    event.listen(engine, "connect", on_connect)
    if immediate:
        _serialise_writers(engine, url, busy_timeout_ms / 1000)
    else:
        event.listen(engine, "begin", lambda connection: connection.exec_driver_sql("BEGIN"))
    return engine


def get_engine(*, write: bool = False) -> Engine:
    settings = get_settings()
    return engine_for(settings.db_url, settings.busy_timeout_ms, immediate=write)


@contextmanager
def write_session(url: str | None = None) -> Iterator[Session]:
    """The one way to write: a session whose every transaction holds the database's write lock from
    its first statement to COMMIT or ROLLBACK (see the module docstring for each engine).

        with write_session() as session:
            pair = session.get(Pair, pair_id)   # read ...
            pair.n_manual += 1                  # ... then write: nobody wrote in between
            session.commit()
    """
    if url is None:
        engine = get_engine(write=True)
    else:
        engine = engine_for(url, get_settings().busy_timeout_ms, immediate=True)
    with Session(engine) as session:
        yield session


@contextmanager
def session_scope(url: str | None = None, *, write: bool = False) -> Iterator[Session]:
    """A session outside a request (CLI, jobs); `url` picks another database."""
    engine = engine_for(url, immediate=write) if url else get_engine(write=write)
    with Session(engine) as session:
        yield session


def upgrade_database(url: str | None = None) -> None:
    """Apply every Alembic migration up to head (what `knots serve` does on start)."""
    from app.migrate import upgrade_head

    upgrade_head(url or get_settings().db_url)
