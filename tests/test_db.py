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
