"""The login rate limit lives in the database, so every server process counts the same failures."""

from __future__ import annotations

import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from fastapi.testclient import TestClient
from sqlalchemy import func, select
from sqlmodel import Session

from app.config import Settings, get_settings
from app.db import engine_for
from app.models import LoginFailure
from app.web.main import create_app

PASSWORD = "correct horse battery"


def _client_app(data_dir: str):  # type: ignore[no-untyped-def]
    settings = Settings(data_dir=Path(data_dir), workers=1, run_jobs=False)
    app = create_app(settings, run_jobs=False)
    app.dependency_overrides[get_settings] = lambda: settings
    return app


def _sign_in(client: TestClient, name: str, password: str) -> int:
    return client.post("/api/auth/login", json={"name": name, "password": password}).status_code


def _other_process(data_dir: str, wrong: int) -> list[int]:
    """Another server process: its own app, its own memory, the same database."""
    with TestClient(_client_app(data_dir)) as client:
        return [_sign_in(client, "viewer-user", "wrong password") for _ in range(wrong)] + [
            _sign_in(client, "viewer-user", PASSWORD)
        ]


def test_two_server_processes_share_the_limit(settings: Settings, tokens: dict[str, str]) -> None:
    first = settings.login_max_failures - 2
    with TestClient(_client_app(str(settings.data_dir))) as client:
        assert [_sign_in(client, "viewer-user", "wrong password") for _ in range(first)] == [401] * first
        # In a process of its own, the last two failures fill the window; the right password then waits.
        with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
            assert pool.submit(_other_process, str(settings.data_dir), 2).result(timeout=120) == [
                401,
                401,
                429,
            ]
        # And this process sees the other's failures too.
        assert _sign_in(client, "viewer-user", PASSWORD) == 429
        assert _sign_in(client, "admin-user", PASSWORD) == 200


def test_two_app_instances_share_the_limit(settings: Settings, tokens: dict[str, str]) -> None:
    one, two = _client_app(str(settings.data_dir)), _client_app(str(settings.data_dir))
    with TestClient(one) as first, TestClient(two) as second:
        for client in [first, second] * 2 + [first]:
            assert _sign_in(client, "reviewer-user", "nope nope") == 401
        blocked = second.post("/api/auth/login", json={"name": "reviewer-user", "password": PASSWORD})
        assert blocked.status_code == 429 and 1 <= int(blocked.headers["retry-after"]) <= 61


def test_success_clears_the_name_and_old_failures_are_pruned(
    settings: Settings, tokens: dict[str, str]
) -> None:
    engine = engine_for(settings.db_url)

    def count(key: str) -> int:
        with Session(engine) as session:
            stmt = select(func.count()).select_from(LoginFailure).where(LoginFailure.key == key)
            return int(session.execute(stmt).scalar_one())

    with Session(engine) as session:
        session.add(LoginFailure(key="user:long-gone", at_s=time.time() - 10 * settings.login_window_s))
        session.commit()
    with TestClient(_client_app(str(settings.data_dir))) as client:
        for _ in range(settings.login_max_failures - 1):
            assert _sign_in(client, "viewer-user", "wrong password") == 401
        assert count("user:long-gone") == 0  # pruned with the first new failure
        assert count("user:viewer-user") == settings.login_max_failures - 1
        assert _sign_in(client, "viewer-user", PASSWORD) == 200
        assert count("user:viewer-user") == 0  # a success clears the name ...
        assert count("ip:testclient") == settings.login_max_failures - 1  # ... but not the address
        for _ in range(settings.login_max_failures):
            assert _sign_in(client, "viewer-user", "wrong password") == 401
        assert _sign_in(client, "viewer-user", PASSWORD) == 429


def test_failures_outside_the_window_do_not_count(settings: Settings, tokens: dict[str, str]) -> None:
    with Session(engine_for(settings.db_url)) as session:
        old = time.time() - settings.login_window_s - 1
        session.add_all([LoginFailure(key="user:viewer-user", at_s=old) for _ in range(20)])
        session.add_all([LoginFailure(key="ip:testclient", at_s=old) for _ in range(40)])
        session.commit()
    with TestClient(_client_app(str(settings.data_dir))) as client:
        assert _sign_in(client, "viewer-user", PASSWORD) == 200


def test_the_address_gets_four_times_the_room(settings: Settings, tokens: dict[str, str]) -> None:
    with Session(engine_for(settings.db_url)) as session:
        now = time.time()
        limit = 4 * settings.login_max_failures
        session.add_all([LoginFailure(key="ip:testclient", at_s=now) for _ in range(limit - 1)])
        session.commit()
    with TestClient(_client_app(str(settings.data_dir))) as client:
        assert _sign_in(client, "admin-user", "wrong password") == 401  # the address's last try
        assert _sign_in(client, "admin-user", PASSWORD) == 429  # every name from it waits now
