"""The job tests use the server fixtures (settings on tmp_path, client, a tiny survey)."""

from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient

from app.config import Settings, get_settings
from app.web.main import create_app
from tests.api.conftest import bundle_zip, session, settings, survey  # noqa: F401
from tests.support.accounts import bearer, make_user


@pytest.fixture
def client(settings: Settings) -> Iterator[TestClient]:  # noqa: F811
    """A client whose app runs the job executor (one worker process)."""
    app = create_app(settings, run_jobs=True)
    app.dependency_overrides[get_settings] = lambda: settings
    # Signed in as an admin through an API token (tests/auth covers the other roles).
    token = make_user(settings.db_url, "test-admin", "admin")
    with TestClient(app, headers=bearer(token)) as test_client:
        yield test_client
