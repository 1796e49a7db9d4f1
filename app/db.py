"""Database engine and sessions; SQLite is set up once here (WAL, foreign keys, busy timeout)."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from functools import lru_cache
from typing import Any

from sqlalchemy import event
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


def _write_lock(url: str) -> threading.Lock:
    """The process's lock for writers to `url`, shared by every immediate engine on it."""
    with _WRITE_LOCKS_GUARD:
        return _WRITE_LOCKS.setdefault(url, threading.Lock())


def _serialise_writers(engine: Engine, url: str, wait_s: float) -> None:
    """Queue this process's writers on a lock held from BEGIN IMMEDIATE to COMMIT or ROLLBACK.

    SQLite's busy handler retries a blocked writer after sleeps growing to 100 ms, so under a
    steady stream of saves an unlucky request waits many rounds while others slip in. Threads of
    one process instead wait on a lock that wakes the next one as soon as the writer commits;
    writers in other processes (job workers) still meet each other through busy_timeout.
    """
    lock = _write_lock(url)
    holders: set[int] = set()
    dialect = engine.dialect
    plain_commit, plain_rollback = dialect.do_commit, dialect.do_rollback

    def raw(dbapi_connection: Any) -> Any:
        # The pool hands its proxy to do_rollback on reset; the lock is keyed by the real connection.
        return getattr(dbapi_connection, "dbapi_connection", dbapi_connection)

    def release(dbapi_connection: Any) -> None:
        key = id(raw(dbapi_connection))
        if key in holders:
            holders.discard(key)
            lock.release()

    def begin(connection: Any) -> None:
        key = id(raw(connection.connection.dbapi_connection))
        # A timeout, not a deadlock, if one thread ever nests two write transactions.
        acquired = key not in holders and lock.acquire(timeout=wait_s)
        if acquired:
            holders.add(key)
        try:
            connection.exec_driver_sql("BEGIN IMMEDIATE")
        except BaseException:
            if acquired:
                holders.discard(key)
                lock.release()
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


@lru_cache(maxsize=16)
def engine_for(url: str, busy_timeout_ms: int = 30_000, *, immediate: bool = False) -> Engine:
    """One engine per database URL, kind and process (job workers open their own).

    `immediate` engines start every transaction with BEGIN IMMEDIATE: a writer that reads first
    then takes the write lock up front and waits its turn (busy_timeout) instead of failing when
    another writer committed in between, which is what SQLite does to a deferred transaction.
    """
    if not url.startswith("sqlite"):
        return create_engine(url, pool_pre_ping=True)
    engine = create_engine(
        url,
        connect_args={"check_same_thread": False, "timeout": busy_timeout_ms / 1000},
        pool_size=16,
        max_overflow=16,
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


def get_session() -> Iterator[Session]:
    """FastAPI dependency: one read session per request."""
    with Session(get_engine()) as session:
        yield session


def get_write_session() -> Iterator[Session]:
    """FastAPI dependency: a session whose transactions take the write lock up front."""
    with Session(get_engine(write=True)) as session:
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
