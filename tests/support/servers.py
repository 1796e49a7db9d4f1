"""The PostgreSQL + RQ test run (`pytest --db postgres`): a database and a queue of this run's own.

Several people run the tests on one machine at once, so each run creates the database
`knots_test_<pid>_<random>` on the server of `KNOTS_TEST_POSTGRES_URL` (dropped at the end) and uses the
queue and Redis key prefix of the same name, and starts one `knots worker` on it. Every test then runs
with `KNOTS_DATABASE_URL` and `KNOTS_QUEUE_URL` set, so the app under test, its job dispatcher
(`RQExecutor`) and the worker meet on the real servers; the tables are emptied after each test.
"""

from __future__ import annotations

import os
import secrets
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sqlalchemy import create_engine, make_url, text
from sqlalchemy.engine import Engine

ROOT = Path(__file__).resolve().parents[2]
POSTGRES_URL = os.environ.get("KNOTS_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test")
REDIS_URL = os.environ.get("KNOTS_TEST_REDIS_URL", "redis://127.0.0.1:6379/0")


class NoServer(Exception):
    """PostgreSQL or Redis does not answer."""


def admin_engine(url: str | None = None) -> Engine:
    options = {"connect_timeout": 3}
    return create_engine(url or POSTGRES_URL, isolation_level="AUTOCOMMIT", connect_args=options)


def check_servers() -> None:
    try:
        with admin_engine().connect() as connection:
            connection.execute(text("SELECT 1"))
    except Exception as exc:
        raise NoServer(f"no PostgreSQL server answers at {POSTGRES_URL} ({type(exc).__name__})") from None
    import redis

    try:
        redis.Redis.from_url(REDIS_URL, socket_connect_timeout=3).ping()
    except redis.RedisError as exc:
        raise NoServer(f"no Redis server answers at {REDIS_URL} ({type(exc).__name__})") from None


def create_database(name: str) -> str:
    """Create database `name` on the test server; returns its URL."""
    with admin_engine().connect() as connection:
        connection.execute(text(f'CREATE DATABASE "{name}"'))
    return make_url(POSTGRES_URL).set(database=name).render_as_string(hide_password=False)


def drop_database(name: str) -> None:
    with admin_engine().connect() as connection:
        connection.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))


def delete_queue_keys(prefix: str) -> None:
    import redis

    client = redis.Redis.from_url(REDIS_URL)
    keys = list(client.scan_iter(match=f"*{prefix}*", count=1000))
    for start in range(0, len(keys), 500):
        client.delete(*keys[start : start + 500])


def start_worker(env: dict[str, str], log: Path, name: str) -> subprocess.Popen[bytes]:
    """`knots worker` in a session of its own (a SIGKILL of its group is a dead machine)."""
    full_env = {k: v for k, v in os.environ.items() if k != "KNOTS_DATA_DIR"} | env
    return subprocess.Popen(
        [sys.executable, "-m", "app.cli", "worker", "--name", name],
        env=full_env,
        stdout=log.open("ab"),
        stderr=subprocess.STDOUT,
        start_new_session=True,
        cwd=ROOT,
    )


def stop_worker(process: subprocess.Popen[bytes]) -> None:
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGTERM)
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(timeout=20)


@dataclass
class ServerRun:
    """This run's database, queue and worker."""

    name: str = field(default_factory=lambda: f"knots_test_{os.getpid()}_{secrets.token_hex(4)}")
    database_url: str = ""
    log_dir: Path = Path()
    workers: list[subprocess.Popen[bytes]] = field(default_factory=list)
    saved_env: dict[str, str | None] = field(default_factory=dict)
    started: int = 0
    keep_rows: bool = False  # a module's fixture holds rows across its tests

    @property
    def env(self) -> dict[str, str]:
        return {
            "KNOTS_DATABASE_URL": self.database_url,
            "KNOTS_QUEUE_URL": REDIS_URL,
            "KNOTS_QUEUE_NAME": self.name,
        }

    def start(self, log_dir: Path) -> None:
        from app.migrate import upgrade_head

        self.log_dir = log_dir
        log_dir.mkdir(parents=True, exist_ok=True)
        self.database_url = create_database(self.name)
        upgrade_head(self.database_url)
        for key, value in self.env.items():
            self.saved_env[key] = os.environ.get(key)
            os.environ[key] = value
        self.workers.append(self.start_worker())

    def start_worker(self, **env: str) -> subprocess.Popen[bytes]:
        """Another `knots worker` (on this run's queue unless `env` names another)."""
        self.started += 1
        name = f"{self.name}-w{self.started}"
        return start_worker(self.env | env, self.log_dir / f"worker-{self.started}.log", name)

    def worker_log(self) -> str:
        return "\n".join(path.read_text()[-2000:] for path in sorted(self.log_dir.glob("worker-*.log")))

    def hold_rows(self, request: Any) -> None:
        """Keep the database's rows until the end of ``request``'s scope (a module fixture's rows are
        otherwise emptied after its first test), then empty it once."""
        self.keep_rows = True

        def release() -> None:
            self.keep_rows = False
            self.empty_tables()

        request.addfinalizer(release)

    def empty_tables(self) -> None:
        """Between tests: drop what is queued and every row (ids keep counting, so a chunk of an earlier
        test's job that a worker still runs finds its job gone and skips)."""
        import redis
        from rq import Queue
        from sqlmodel import SQLModel

        import app.models  # noqa: F401

        Queue(self.name, connection=redis.Redis.from_url(REDIS_URL)).empty()
        tables = ", ".join(f'"{table.name}"' for table in SQLModel.metadata.sorted_tables)
        with admin_engine(self.database_url).connect() as connection:
            connection.execute(text("SET lock_timeout = '20s'"))
            connection.execute(text(f"TRUNCATE {tables} CASCADE"))

    def stop(self) -> None:
        for process in self.workers:
            stop_worker(process)
        for key, value in self.saved_env.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        from app.db import engine_for

        engine_for.cache_clear()  # close nothing explicitly: DROP ... WITH (FORCE) ends the sessions
        drop_database(self.name)
        delete_queue_keys(self.name)


def wait_for(predicate, timeout_s: float, what: str) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
