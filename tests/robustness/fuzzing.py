"""Schemathesis over the app's own OpenAPI schema, in process: every operation gets generated requests
(as an admin, with a real survey and a registered model row, so ids 1, 2, ... exist) and any 5xx is
collected. Used by tests/robustness/test_fuzz.py and benchmarks/fuzz_api.py."""

from __future__ import annotations

import os
import time
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, Phase, given
from hypothesis import settings as hypothesis_settings
from hypothesis import strategies as st
from sqlmodel import Session

from app.config import Settings, get_settings
from app.db import engine_for
from app.models import DetectionModel
from app.web.main import create_app
from tests.support.accounts import bearer, make_user
from tests.support.bundles import CLASSES, make_bundle, zip_folder

# Uploads take raw bytes: random ones, and now and then a real zip header over garbage.
for _media_type in ("application/zip", "application/octet-stream"):
    _zip_like = st.binary(max_size=512).map(lambda b: b"PK\x03\x04" + b)
    schemathesis.openapi.media_type(_media_type, st.one_of(st.binary(max_size=2048), _zip_like))


@dataclass
class FuzzReport:
    requests: int = 0
    operations: int = 0
    elapsed_s: float = 0.0
    statuses: Counter[int] = field(default_factory=Counter)
    server_errors: list[str] = field(default_factory=list)

    @property
    def n_server_errors(self) -> int:
        return sum(n for status, n in self.statuses.items() if status >= 500)


@contextmanager
def fuzz_target(root: Path) -> Iterator[tuple[Any, str]]:
    """(app, admin token) over a fresh data folder with one survey and one model row."""
    settings = Settings(data_dir=root / "data", workers=1, run_jobs=False)
    app = create_app(settings, run_jobs=False)
    app.dependency_overrides[get_settings] = lambda: settings
    old_env = os.environ.get("KNOTS_DATA_DIR")
    os.environ["KNOTS_DATA_DIR"] = str(root / "data")
    get_settings.cache_clear()
    try:
        token = make_user(settings.db_url, "fuzzer", "admin")
        with TestClient(app, headers=bearer(token)) as client:
            bundle = zip_folder(make_bundle(root / "bundle"), root / "bundle.zip")
            made = client.post(
                "/api/surveys", content=bundle.read_bytes(), headers={"Content-Type": "application/zip"}
            )
            assert made.status_code == 201, made.text
            with Session(engine_for(settings.db_url)) as session:
                # A model row (its file absent): detect and evaluate jobs validate against it.
                session.add(DetectionModel(name="fuzz", survey_id=made.json()["id"], path="none.pt",
                                           sha256="0" * 64, names=CLASSES, mapping={}))
                session.commit()
            yield app, token
    finally:
        if old_env is None:
            os.environ.pop("KNOTS_DATA_DIR", None)
        else:
            os.environ["KNOTS_DATA_DIR"] = old_env
        get_settings.cache_clear()


def fuzz_schema(app: Any, token: str, *, per_operation: int, seed: int | None = 0) -> FuzzReport:
    """`per_operation` generated requests for every operation (generation only, no shrinking)."""
    report = FuzzReport()
    schema = schemathesis.openapi.from_asgi("/openapi.json", app, headers=bearer(token))
    start_s = time.perf_counter()
    for result in schema.get_all_operations():
        operation = result.ok()
        report.operations += 1

        @given(case=operation.as_strategy())
        @hypothesis_settings(
            max_examples=per_operation,
            deadline=None,
            derandomize=seed is not None,
            database=None,
            phases=[Phase.explicit, Phase.generate],
            suppress_health_check=list(HealthCheck),
        )
        def check(case: Any) -> None:
            response = case.call(headers=bearer(token))
            report.requests += 1
            report.statuses[response.status_code] += 1
            if response.status_code >= 500 and len(report.server_errors) < 20:
                where = f"{case.method} {case.formatted_path} {case.query or ''}"
                report.server_errors.append(f"{where}: {response.status_code} {response.text[:300]}")

        check()
    report.elapsed_s = time.perf_counter() - start_s
    return report
