"""Fixtures for the account tests: an app with login on, and one API token per role."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient

from app.config import Settings, get_settings
from app.web.main import create_app
from tests.api.conftest import bundle_zip, settings, upload  # noqa: F401
from tests.support.accounts import bearer, make_user

ROLES = ("viewer", "reviewer", "admin")


@pytest.fixture
def app(settings: Settings):  # type: ignore[no-untyped-def]  # noqa: F811
    application = create_app(settings, run_jobs=False)
    application.dependency_overrides[get_settings] = lambda: settings
    return application


@pytest.fixture
def tokens(settings: Settings) -> dict[str, str]:  # noqa: F811
    """An API token for a user of each role (passwords are 'correct horse battery')."""
    return {role: make_user(settings.db_url, f"{role}-user", role) for role in ROLES}


@pytest.fixture
def anon(app, tokens: dict[str, str]) -> Iterator[TestClient]:  # type: ignore[no-untyped-def]
    """A client that sends no credentials (the users exist already)."""
    with TestClient(app, follow_redirects=False) as client:
        yield client


@pytest.fixture
def survey(anon: TestClient, tokens: dict[str, str], bundle_zip) -> dict:  # type: ignore[no-untyped-def,type-arg]  # noqa: F811
    response = anon.post(
        "/api/surveys",
        content=bundle_zip.read_bytes(),
        headers={"Content-Type": "application/zip", **bearer(tokens["admin"])},
    )
    assert response.status_code == 201, response.text
    return response.json()  # type: ignore[no-any-return]
