"""Fixtures for the server tests: settings on tmp_path, a migrated database, a client, a tiny survey."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session

from app.config import Settings, get_settings
from app.db import engine_for
from app.web.main import create_app
from tests.support.accounts import bearer, make_user
from tests.support.bundles import make_bundle, zip_folder


@pytest.fixture
def settings(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Settings]:
    monkeypatch.setenv("KNOTS_DATA_DIR", str(tmp_path / "data"))
    monkeypatch.setenv("KNOTS_WORKERS", "1")
    get_settings.cache_clear()
    yield get_settings()
    get_settings.cache_clear()


@pytest.fixture
def client(settings: Settings) -> Iterator[TestClient]:
    app = create_app(settings, run_jobs=False)
    app.dependency_overrides[get_settings] = lambda: settings
    # Signed in as an admin through an API token (tests/auth covers the other roles).
    token = make_user(settings.db_url, "test-admin", "admin")
    with TestClient(app, headers=bearer(token)) as test_client:
        yield test_client


@pytest.fixture
def session(client: TestClient, settings: Settings) -> Iterator[Session]:
    with Session(engine_for(settings.db_url)) as db_session:
        yield db_session


@pytest.fixture
def bundle_zip(tmp_path: Path) -> Path:
    return zip_folder(make_bundle(tmp_path / "bundle"), tmp_path / "bundle.zip")


def upload(client: TestClient, zip_path: Path, **params: object):  # type: ignore[no-untyped-def]
    return client.post(
        "/api/surveys",
        content=zip_path.read_bytes(),
        params=params,
        headers={"Content-Type": "application/zip"},
    )


@pytest.fixture
def survey(client: TestClient, bundle_zip: Path) -> dict:  # type: ignore[type-arg]
    response = upload(client, bundle_zip)
    assert response.status_code == 201, response.text
    return response.json()
