"""Fuzz every operation of the app's own OpenAPI schema in process (schemathesis): never a 500."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, Phase, given
from hypothesis import settings as hypothesis_settings
from hypothesis import strategies as st

from app.config import Settings, get_settings
from app.main import create_app
from tests.accounts import bearer, make_user
from tests.bundles import make_bundle, zip_folder

MAX_EXAMPLES = 12
# Uploads take raw bytes: random ones, and now and then a real zip header over garbage.
for media_type in ("application/zip", "application/octet-stream"):
    zip_like = st.binary(max_size=512).map(lambda b: b"PK\x03\x04" + b)
    schemathesis.openapi.media_type(media_type, st.one_of(st.binary(max_size=2048), zip_like))
_state: dict[str, object] = {}


@pytest.fixture(scope="module")
def fuzz_app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[object]:
    """One app with a real survey (so ids 1, 2, ... exist) and an admin token, for the whole module."""
    root = tmp_path_factory.mktemp("fuzz")
    settings = Settings(data_dir=root / "data", workers=1, run_jobs=False)
    app = create_app(settings, run_jobs=False)
    app.dependency_overrides[get_settings] = lambda: settings
    mp = pytest.MonkeyPatch()
    mp.setenv("KNOTS_DATA_DIR", str(root / "data"))
    get_settings.cache_clear()
    token = make_user(settings.db_url, "fuzzer", "admin")
    with TestClient(app, headers=bearer(token)) as client:
        bundle = zip_folder(make_bundle(Path(root) / "bundle"), Path(root) / "bundle.zip")
        zip_type = {"Content-Type": "application/zip"}
        made = client.post("/api/surveys", content=bundle.read_bytes(), headers=zip_type)
        assert made.status_code == 201, made.text
        _state["token"] = token
        yield app
    mp.undo()
    get_settings.cache_clear()


def _operations(app: object) -> list:  # type: ignore[type-arg]
    schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    return [result.ok() for result in schema.get_all_operations()]


def test_no_operation_answers_500(fuzz_app: object) -> None:
    """Bounded examples per operation (generation only, no shrinking), each answered below 500."""
    failures: list[str] = []
    timings: list[tuple[float, str]] = []
    for operation in _operations(fuzz_app):
        _state["found"] = []

        @given(case=operation.as_strategy())
        @hypothesis_settings(
            max_examples=MAX_EXAMPLES,
            deadline=None,
            derandomize=True,
            database=None,
            phases=[Phase.explicit, Phase.generate],
            suppress_health_check=list(HealthCheck),
        )
        def check(case) -> None:  # type: ignore[no-untyped-def]
            response = case.call(headers=bearer(str(_state["token"])))
            found: list[str] = _state["found"]  # type: ignore[assignment]
            if response.status_code >= 500 and len(found) < 2:
                where = f"{case.method} {case.formatted_path} {case.query or ''}"
                found.append(f"{where}: {response.status_code} {response.text[:300]}")

        start_s = time.perf_counter()
        check()
        timings.append((time.perf_counter() - start_s, operation.label))
        failures.extend(_state["found"])  # type: ignore[arg-type]
    assert len(timings) > 25
    assert not failures, "\n".join(failures)
