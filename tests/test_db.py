"""Writers of one process share the database without errors, and a failed writer frees the others."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
from sqlalchemy import text
from sqlalchemy.exc import IntegrityError
from sqlmodel import Session

from app.db import engine_for


@pytest.fixture
def url(tmp_path: Path) -> str:
    url = f"sqlite:///{tmp_path / 'w.db'}"
    with engine_for(url).begin() as connection:
        connection.execute(text("CREATE TABLE counter (id INTEGER PRIMARY KEY, n INTEGER NOT NULL)"))
        connection.execute(text("INSERT INTO counter VALUES (1, 0)"))
    return url


def test_concurrent_writers_all_commit_and_none_is_lost(url: str) -> None:
    errors: list[BaseException] = []

    def writer() -> None:
        try:
            for _ in range(50):
                with Session(engine_for(url, immediate=True)) as session:
                    # Read then write in one transaction: a lost update would show in the total.
                    n = session.execute(text("SELECT n FROM counter WHERE id = 1")).scalar_one()
                    session.execute(text("UPDATE counter SET n = :n WHERE id = 1"), {"n": n + 1})
                    session.commit()
        except BaseException as exc:  # noqa: BLE001 - reported by the assertion below
            errors.append(exc)

    threads = [threading.Thread(target=writer) for _ in range(8)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=120)
    assert not errors
    with Session(engine_for(url)) as session:
        assert session.execute(text("SELECT n FROM counter")).scalar_one() == 8 * 50


def test_a_failed_or_abandoned_write_does_not_block_the_next_writer(url: str) -> None:
    engine = engine_for(url, immediate=True, busy_timeout_ms=5_000)
    with Session(engine) as session, pytest.raises(IntegrityError):
        session.execute(text("INSERT INTO counter VALUES (1, 5)"))  # duplicate key
    with Session(engine) as session:
        session.execute(text("UPDATE counter SET n = 7"))
        # Closed without commit: rolled back, and the next writer must not wait for it.
    done = threading.Event()

    def next_writer() -> None:
        with Session(engine) as session:
            session.execute(text("UPDATE counter SET n = 9"))
            session.commit()
        done.set()

    thread = threading.Thread(target=next_writer)
    thread.start()
    thread.join(timeout=4)
    assert done.is_set()
    with Session(engine_for(url)) as session:
        assert session.execute(text("SELECT n FROM counter")).scalar_one() == 9


def _count_in_a_loop(url: str, n: int, hold_s: float, busy_timeout_ms: int) -> list[str]:
    """One process's writer: n read-then-write increments that hold the write lock hold_s each."""
    import time

    from sqlalchemy.exc import OperationalError

    errors: list[str] = []
    engine = engine_for(url, busy_timeout_ms, immediate=True)
    for _ in range(n):
        try:
            with Session(engine) as session:
                value = session.execute(text("SELECT n FROM counter WHERE id = 1")).scalar_one()
                time.sleep(hold_s)
                session.execute(text("UPDATE counter SET n = :n WHERE id = 1"), {"n": value + 1})
                session.commit()
        except OperationalError as exc:
            errors.append(str(exc.orig))
    return errors


def test_writers_in_several_processes_queue_on_the_file_lock(url: str) -> None:
    """Without the cross-process lock these writers meet in SQLite's busy handler (sleeps growing to
    100 ms while the other process keeps taking the lock) and some fail with "database is locked"
    within the short busy timeout; with it they take turns and all commit."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    n, processes = 150, 3
    with ProcessPoolExecutor(processes, mp_context=multiprocessing.get_context("spawn")) as pool:
        results = list(
            pool.map(
                _count_in_a_loop, [url] * processes, [n] * processes, [0.001] * processes, [250] * processes
            )
        )
    assert [errors for errors in results if errors] == []
    with Session(engine_for(url)) as session:
        assert session.execute(text("SELECT n FROM counter")).scalar_one() == processes * n


def _try_lock(path: str) -> bool:
    """Whether another open file (as another process holds it) gets the write lock right now."""
    import fcntl
    import os

    fd = os.open(path, os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    finally:
        os.close(fd)  # closing the file drops its lock
    return True


def test_the_file_lock_is_held_by_a_write_and_released_after_rollback_or_exception(url: str) -> None:
    from app.db import lock_file_path

    path = lock_file_path(url)
    assert path is not None and path.name == "w.db.writelock"
    engine = engine_for(url, immediate=True, busy_timeout_ms=2_000)
    with Session(engine) as session:
        session.execute(text("UPDATE counter SET n = 1"))
        assert not _try_lock(str(path))  # held from BEGIN IMMEDIATE ...
        session.commit()
    assert _try_lock(str(path))  # ... to COMMIT
    with Session(engine) as session, pytest.raises(IntegrityError):
        session.execute(text("INSERT INTO counter VALUES (1, 5)"))
    assert _try_lock(str(path))
    with pytest.raises(RuntimeError), Session(engine) as session:
        session.execute(text("UPDATE counter SET n = 2"))
        raise RuntimeError("a request failing mid-transaction")
    assert _try_lock(str(path))
    with Session(engine) as session:
        session.execute(text("UPDATE counter SET n = 3"))
        session.rollback()
    assert _try_lock(str(path))


def test_memory_and_other_databases_have_no_lock_file() -> None:
    from app.db import lock_file_path

    assert lock_file_path("sqlite://") is None
    assert lock_file_path("sqlite:///:memory:") is None
    assert lock_file_path("postgresql://u@h/db") is None


@pytest.fixture
def pg_url(server_run: object) -> str:
    """A counter table in this run's PostgreSQL database (runs with --db postgres)."""
    from app.config import get_settings

    get_settings.cache_clear()
    url = get_settings().db_url
    assert url.startswith("postgresql")
    with engine_for(url).begin() as connection:
        connection.execute(text("DROP TABLE IF EXISTS counter"))
        connection.execute(text("CREATE TABLE counter (id INTEGER PRIMARY KEY, n INTEGER NOT NULL)"))
        connection.execute(text("INSERT INTO counter VALUES (1, 0)"))
    yield url
    with engine_for(url).begin() as connection:
        connection.execute(text("DROP TABLE counter"))


def test_postgres_writers_in_threads_lose_no_update(pg_url: str) -> None:
    """READ COMMITTED alone loses updates here (two writers read the same n); write_session does not."""
    from app.db import write_session

    errors: list[BaseException] = []

    def writer() -> None:
        try:
            for _ in range(25):
                with write_session(pg_url) as session:
                    n = session.execute(text("SELECT n FROM counter WHERE id = 1")).scalar_one()
                    session.execute(text("UPDATE counter SET n = :n WHERE id = 1"), {"n": n + 1})
                    session.commit()
        except BaseException as exc:  # noqa: BLE001 - reported by the assertion below
            errors.append(exc)

    threads = [threading.Thread(target=writer) for _ in range(6)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=120)
    assert not errors
    with Session(engine_for(pg_url)) as session:
        assert session.execute(text("SELECT n FROM counter")).scalar_one() == 6 * 25


def test_postgres_write_lock_is_released_by_rollback_and_readers_never_wait(pg_url: str) -> None:
    from app.db import write_session

    with write_session(pg_url) as session, pytest.raises(IntegrityError):
        session.execute(text("INSERT INTO counter VALUES (1, 5)"))  # duplicate key: rolled back
    holder = write_session(pg_url)
    session = holder.__enter__()
    session.execute(text("UPDATE counter SET n = 3"))  # holds the write lock until its transaction ends
    try:
        with Session(engine_for(pg_url)) as reader:  # a reader does not wait for the writer
            assert reader.execute(text("SELECT n FROM counter")).scalar_one() == 0
        done = threading.Event()

        def second_writer() -> None:
            with write_session(pg_url) as other:
                other.execute(text("UPDATE counter SET n = n + 10"))
                other.commit()
            done.set()

        thread = threading.Thread(target=second_writer)
        thread.start()
        assert not done.wait(0.5)  # queued behind the first writer
        session.rollback()
        thread.join(timeout=10)
        assert done.is_set()
    finally:
        holder.__exit__(None, None, None)
    with Session(engine_for(pg_url)) as reader:
        assert reader.execute(text("SELECT n FROM counter")).scalar_one() == 10
