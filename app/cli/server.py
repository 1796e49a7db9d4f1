"""`knots serve`, `knots demo`, `knots worker` and `knots ingest`."""

from __future__ import annotations

import os
import shutil
import signal
import time
from pathlib import Path
from typing import Any

import typer

from app.cli.base import cli, friendly_errors
from app.core.errors import InputError

DEMO_PAIRS = 200
DEMO_SEED = 7


def _settings():  # type: ignore[no-untyped-def]
    from app.config import get_settings

    settings = get_settings()
    settings.ensure_dirs()
    return settings


def _serve(
    host: str, port: int, no_auth: bool = False, web_workers: int | None = None, note: str = ""
) -> None:
    """Serve in one process, or in `web_workers` processes with the job dispatcher in this one.

    `note` is printed under the URL once the server answers there."""
    import uvicorn

    from app.cli.startup import announce_when_answering, base_url, check_port_free, reachable_host
    from app.cli.users import prepare_auth
    from app.config import get_settings

    prepare_auth(host, no_auth)
    settings = get_settings()
    workers = settings.web_workers if web_workers is None else web_workers
    if workers < 1:
        raise InputError(f"--web-workers must be 1 or more, not {workers}", field="web_workers")
    check_port_free(host, port)
    where = "" if workers == 1 else f", {workers} web processes"
    base = base_url(host, port)
    announce = announce_when_answering(
        base_url(reachable_host(host), port),
        f"KnOTS Studio at {base}/  (API docs at {base}/docs{where}; Ctrl+C stops)"
        + (f"\n{note}" if note else ""),
    )
    options: dict[str, Any] = {"host": host, "port": port, "log_level": "warning"}
    if workers == 1:
        # One process: the app runs the job dispatcher itself (KNOTS_RUN_JOBS), as `create_app` does.
        try:
            uvicorn.run("app.web.main:app_factory", factory=True, **options)
        finally:
            announce.set()
        return
    executor = None
    if settings.run_jobs:
        from app.jobs.runner import make_executor

        # The one dispatcher, in this process: it marks the jobs a dead server left running as
        # interrupted once, before any web process takes a request, and never a live job.
        executor = make_executor(settings)
        executor.start()
    # The web processes are spawned with this environment: none of them runs a dispatcher; a job
    # they queue is picked up by the dispatcher here within its poll (1 s).
    os.environ["KNOTS_RUN_JOBS"] = "false"
    # ... and end with this process, even when it is killed outright (app.web.main._exit_with_supervisor).
    os.environ["KNOTS_SUPERVISOR_PID"] = str(os.getpid())
    try:
        uvicorn.run("app.web.main:app_factory", factory=True, workers=workers, **options)
    finally:
        announce.set()
        # uvicorn's supervisor has stopped and joined the web processes (SIGINT, SIGTERM); a second
        # signal now stops this process at once instead of being queued for the supervisor.
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        if executor is not None:
            executor.shutdown()


@cli.command()
@friendly_errors
def serve(
    host: str = typer.Option("127.0.0.1", help="address to listen on"),
    port: int = typer.Option(8000, help="port to listen on"),
    no_auth: bool = typer.Option(False, "--no-auth", help="no login; only with a loopback --host"),
    web_workers: int | None = typer.Option(
        None,
        "--web-workers",
        help="web server processes (default KNOTS_WEB_WORKERS: 2 with two cores or more, else 1)",
    ),
) -> None:
    """Apply the database migrations and serve the app (pages, API, jobs)."""
    from app.cli.users import check_no_auth
    from app.migrate import upgrade_head

    check_no_auth(host, no_auth)
    settings = _settings()
    upgrade_head(settings.db_url)
    _serve(host, port, no_auth, web_workers)


@cli.command()
@friendly_errors
def worker(
    burst: bool = typer.Option(False, "--burst", help="stop once the queue is empty"),
    name: str | None = typer.Option(None, help="worker name shown by `rq info` (default: host and pid)"),
) -> None:
    """Run job chunks from the Redis queue (KNOTS_QUEUE_URL) on this machine until stopped.

    The machine needs the database (KNOTS_DATABASE_URL, PostgreSQL) and the data directory (shared,
    mounted at the server's path or given by KNOTS_DATA_DIR). Ctrl+C or SIGTERM let the running chunk
    commit first; a killed worker's chunk is queued again for another worker.
    """
    from app.config import get_settings
    from app.db import is_sqlite
    from app.jobs.rq_executor import configure_worker, run_worker

    settings = get_settings()
    if not settings.queue_url:
        raise InputError(
            "knots worker takes its chunks from a Redis queue: set KNOTS_QUEUE_URL=redis://HOST:6379/0 "
            "(the server's) and KNOTS_DATABASE_URL=postgresql+psycopg://... (see docs/deploy.md)",
            field="KNOTS_QUEUE_URL",
        )
    if settings.database_url and is_sqlite(settings.database_url):
        typer.echo("warning: a SQLite database is safe only for workers on the server's machine", err=True)
    configure_worker(
        db_url=settings.database_url,
        data_dir=settings.data_dir if "KNOTS_DATA_DIR" in os.environ else None,
    )
    typer.echo(f"worker on queue {settings.queue_name!r} at {settings.queue_url} (Ctrl+C stops)")
    run_worker(settings, burst=burst, name=name)


@cli.command()
@friendly_errors
def ingest(
    path: Path = typer.Argument(..., help="a survey bundle folder or .zip"),
    name: str | None = typer.Option(None, help="survey name (default: survey.json's name)"),
    max_gap_s: float | None = typer.Option(None, help="largest sonar-optical timestamp gap for a pair"),
) -> None:
    """Validate a survey bundle and add it to the database (nothing is kept if anything is wrong)."""
    from sqlmodel import Session

    from app.db import get_engine
    from app.migrate import upgrade_head
    from app.services.ingest import ingest_bundle
    from app.services.surveys import survey_public

    settings = _settings()
    upgrade_head(settings.db_url)
    start_s = time.perf_counter()
    with Session(get_engine(write=True)) as session:
        survey = ingest_bundle(session=session, settings=settings, path=path, name=name, max_gap_s=max_gap_s)
        public = survey_public(session=session, survey=survey)
    elapsed_s = time.perf_counter() - start_s
    counts = public.counts
    gap = f"{public.mean_gap_s * 1000:.1f} ms" if public.mean_gap_s is not None else "n/a"
    typer.echo(
        f"survey {public.id} {public.name!r}: {counts.pairs} pairs ({counts.unpaired_sonar} sonar frames "
        f"unpaired, mean gap {gap}), {counts.optical_boxes} optical boxes, {counts.manual_boxes} manual "
        f"sonar boxes, in {elapsed_s:.1f} s ({counts.pairs / max(elapsed_s, 1e-9):.0f} pairs/s)"
    )
    if public.calibration:
        typer.echo(
            f"calibration: RMS {public.calibration['rms_px']:.3f} px, {public.calibration['n_views']} views"
        )


def run_job_with_progress(job_id: int, label: str) -> dict:  # type: ignore[type-arg]
    """Run a queued job (in this process's pool, or on the queue's workers with KNOTS_QUEUE_URL) with a
    progress bar; returns the job row."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
    from sqlmodel import Session

    from app.db import get_engine
    from app.jobs.runner import FINISHED, make_executor
    from app.models import Job, JobPublic

    settings = _settings()
    executor = make_executor(settings)
    executor.start()
    executor.submit(job_id)
    try:
        with Progress(
            TextColumn(label),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[rate]}"),
            TimeRemainingColumn(),
        ) as bar:
            task = bar.add_task(label, total=None, rate="")
            while True:
                with Session(get_engine()) as session:
                    job = session.get(Job, job_id)
                    assert job is not None
                    row = JobPublic.model_validate(job).model_dump(mode="json")
                rate = f"{row['rate_per_s']:.0f} pairs/s" if row["rate_per_s"] else ""
                bar.update(task, total=row["total"] or None, completed=row["done"], rate=rate)
                if row["status"] in [s.value for s in FINISHED]:
                    return row
                time.sleep(0.3)
    finally:
        executor.shutdown()


@cli.command()
@friendly_errors
def demo(
    host: str = typer.Option("127.0.0.1", help="address to listen on"),
    port: int = typer.Option(8000, help="port to listen on"),
    pairs: int = typer.Option(DEMO_PAIRS, help="pairs to simulate on the first run"),
    no_auth: bool = typer.Option(False, "--no-auth", help="no login; only with a loopback --host"),
    web_workers: int | None = typer.Option(
        None, "--web-workers", help="web server processes (default KNOTS_WEB_WORKERS)"
    ),
) -> None:
    """First run: simulate a survey and ingest it; every run: serve it. The auto-label job is queued
    for the server's own job runner, so the first page opens while it runs (the survey page shows it)."""
    from sqlmodel import Session, col, select

    from app.cli.startup import base_url, check_port_free
    from app.cli.users import check_no_auth

    check_no_auth(host, no_auth)
    check_port_free(host, port)  # now, not after minutes of simulating

    from app.core.sim.config import SimConfig
    from app.core.sim.survey import simulate_survey
    from app.db import get_engine
    from app.jobs.runner import ACTIVE
    from app.migrate import upgrade_head
    from app.models import Job, JobKind, Survey
    from app.services.ingest import ingest_bundle
    from app.services.jobs import submit_job

    settings = _settings()
    upgrade_head(settings.db_url)
    with Session(get_engine()) as session:
        has_survey = session.exec(select(Survey.id).limit(1)).first() is not None
    if has_survey:
        typer.echo(f"reusing the data in {settings.data_dir.resolve()}")
    else:
        bundle = settings.staging_dir / "demo-bundle"
        shutil.rmtree(bundle, ignore_errors=True)
        try:
            from rich.progress import Progress

            with Progress() as bar:
                task = bar.add_task("simulating the demo survey", total=None)
                simulate_survey(
                    bundle,
                    SimConfig(pairs=pairs, seed=DEMO_SEED, name="demo survey"),
                    progress=lambda done, total: bar.update(task, completed=done, total=total),
                )
            typer.echo("ingesting ...")
            with Session(get_engine(write=True)) as session:
                survey = ingest_bundle(session=session, settings=settings, path=bundle, name="demo survey")
                # Queued, not run here: the server's job runner takes it up as it starts.
                submit_job(
                    session=session,
                    kind=JobKind.autolabel,
                    survey_id=survey.id,
                    params={"preset": "default", "params": {}},
                )
        finally:
            shutil.rmtree(bundle, ignore_errors=True)
    with Session(get_engine()) as session:
        labelling = session.exec(
            select(Job.survey_id, Survey.name)
            .join(Survey, col(Survey.id) == col(Job.survey_id))
            .where(col(Job.kind) == JobKind.autolabel, col(Job.status).in_(ACTIVE))
            .order_by(col(Job.id))
        ).all()
    # A job a stopped demo left unfinished resumes as the server starts; either way, say where to watch.
    runs = "in the background" if settings.run_jobs else "once a server with KNOTS_RUN_JOBS=true runs it"
    note = "\n".join(
        f"auto-labelling {name!r} {runs}: the automatic boxes appear as it goes; "
        f"watch it at {base_url(host, port)}/surveys/{survey_id}"
        for survey_id, name in labelling
    )
    _serve(host, port, no_auth, web_workers, note=note)
