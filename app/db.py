"""Database engine and sessions; SQLite is set up once here (WAL, foreign keys, busy timeout)."""

from __future__ import annotations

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

    def on_begin(connection: Any) -> None:
        connection.exec_driver_sql("BEGIN IMMEDIATE" if immediate else "BEGIN")

    event.listen(engine, "connect", on_connect)
    event.listen(engine, "begin", on_begin)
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
