"""Session fixtures shared by every test area: small simulated survey bundles; `--db postgres` runs the
tests on a PostgreSQL database and RQ worker of this run's own (tests/support/servers.py)."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from app.core.sim import SimConfig, simulate_survey

# Small frames keep the session fixture to a few seconds; the full-size one mirrors real data.
SMALL = SimConfig(
    pairs=24,
    seed=7,
    n_beams=128,
    n_ranges=400,
    optical_width=320,
    optical_height=240,
    calibration_images=8,
    manual_fraction=0.5,
    name="small simulated survey",
)
FULL = SimConfig(
    pairs=12, seed=11, calibration_images=0, manual_fraction=0.5, name="full-size simulated survey"
)


@pytest.fixture(scope="session")
def sim_bundle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small simulated bundle (24 pairs, 128 beams x 400 ranges, 320x240 optical), made once per session."""
    return simulate_survey(tmp_path_factory.mktemp("sim") / "bundle", SMALL)


@pytest.fixture(scope="session")
def sim_bundle_full(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A simulated bundle at the default 512 beams x 1500 ranges (12 pairs), made once per session."""
    return simulate_survey(tmp_path_factory.mktemp("sim_full") / "bundle", FULL)


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--db",
        choices=("sqlite", "postgres"),
        default="sqlite",
        help="postgres: run on a new PostgreSQL database (KNOTS_TEST_POSTGRES_URL's server) with jobs on "
        "RQ workers (KNOTS_TEST_REDIS_URL); skipped when no server answers, except in CI",
    )


def pytest_configure(config: pytest.Config) -> None:
    if config.getoption("--db") != "postgres" or hasattr(config, "workerinput"):
        return
    from tests.support.servers import NoServer, ServerRun, check_servers

    try:
        check_servers()
    except NoServer as exc:
        message = f"the PostgreSQL + RQ test run needs both servers: {exc}"
        if os.environ.get("CI"):
            pytest.exit(f"{message}; CI on this machine must run it", returncode=1)
        pytest.exit(f"SKIPPED {message}. Start them or set KNOTS_TEST_POSTGRES_URL / KNOTS_TEST_REDIS_URL.",
                    returncode=0)
    run = ServerRun()
    run.start(Path(tempfile.mkdtemp(prefix=f"{run.name}-")))
    config.stash[_RUN_KEY] = run


def pytest_unconfigure(config: pytest.Config) -> None:
    run = config.stash.get(_RUN_KEY, None)
    if run is not None:
        run.stop()


def pytest_report_header(config: pytest.Config) -> str | None:
    run = config.stash.get(_RUN_KEY, None)
    return f"database: PostgreSQL {run.name}, jobs on RQ queue {run.name}" if run else None


_RUN_KEY = pytest.StashKey["object"]()


@pytest.fixture(scope="session")
def server_run(request: pytest.FixtureRequest):  # type: ignore[no-untyped-def]
    """This run's PostgreSQL database, queue and worker (tests that need them skip on SQLite)."""
    run = request.config.stash.get(_RUN_KEY, None)
    if run is None:
        pytest.skip("runs with --db postgres (PostgreSQL and RQ workers)")
    return run


@pytest.fixture(autouse=True)
def _empty_postgres_tables(request: pytest.FixtureRequest) -> Iterator[None]:
    yield
    run = request.config.stash.get(_RUN_KEY, None)
    if run is not None and not run.keep_rows:
        run.empty_tables()
