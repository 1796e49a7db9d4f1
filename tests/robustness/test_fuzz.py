"""Fuzz every operation of the app's own OpenAPI schema in process (schemathesis): never a 500."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.robustness.fuzzing import fuzz_schema, fuzz_target


@pytest.fixture
def target(tmp_path: Path) -> Iterator[tuple[object, str]]:
    """A fresh server per test: a fuzz run may revoke its own token (logout, token delete), and the
    next run must not start signed out."""
    with fuzz_target(tmp_path) as app_and_token:
        yield app_and_token


def test_no_operation_answers_500(target: tuple[object, str]) -> None:
    """A quick pass: 12 generated requests per operation, each answered below 500."""
    report = fuzz_schema(*target, per_operation=12)
    assert report.operations > 25
    assert not report.server_errors, "\n".join(report.server_errors)


@pytest.mark.slow
def test_a_thousand_generated_requests_answer_no_500(target: tuple[object, str]) -> None:
    """At least 1,000 generated requests across the API (derandomized: CI's verdict repeats), no 500.
    A larger run: `python benchmarks/fuzz_api.py --per-operation 200`."""
    report = fuzz_schema(*target, per_operation=32, seed=1)
    print(f"{report.requests} requests over {report.operations} operations in {report.elapsed_s:.0f} s: "
          f"{dict(sorted(report.statuses.items()))}")
    assert report.requests >= 1000, report.requests
    assert report.n_server_errors == 0, "\n".join(report.server_errors)
