"""Scale-out benchmarks on PostgreSQL and RQ workers (docs/server.md, "Scale-out"); prints numbers.

  bench_scale.py workers [--pairs 600] [--repeats 2]   auto-label pairs/s with 1 and 2 `knots worker`s
  bench_scale.py survey [--pairs 1000000]              pair list / detail latency and the dashboard on a
                                                       survey of that many rows generated in PostgreSQL
  bench_scale.py survey --reuse URL                    the same on a database a `--keep` run left (its
                                                       largest survey; migrated to head first)
  bench_scale.py ingest [--pairs 10000]                ingest of a bundle of that many pairs into PostgreSQL
  bench_scale.py chunks [--pairs 300] [--chunk-pairs 10,25,50]
                                                       an auto-label chunk's phases, run in this process

Each run creates its own database `knots_bench_<pid>_<random>` on --postgres (dropped at the end) and its
own queue on --redis. Run it with `nice` on a shared machine.
"""

from __future__ import annotations

import argparse
import os
import secrets
import shutil
import statistics
import sys
import tempfile
import time
from datetime import UTC
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "benchmarks")]

import httpx  # noqa: E402
import numpy as np  # noqa: E402
from sqlalchemy import select, text  # noqa: E402
from sqlmodel import Session  # noqa: E402

from app.config import Settings  # noqa: E402
from app.db import engine_for, write_session  # noqa: E402
from app.jobs.runner import FINISHED  # noqa: E402
from app.migrate import upgrade_head  # noqa: E402
from app.models import Job, JobKind, Pair  # noqa: E402
from app.services.ingest import ingest_bundle  # noqa: E402
from tests.support import servers  # noqa: E402

SIM_SMALL = {"n_beams": 128, "n_ranges": 400, "optical_width": 320, "optical_height": 240}


def simulated(path: Path, pairs: int, **config: object) -> Path:
    """A simulated bundle, made once and kept under /tmp."""
    if (path / "survey.json").is_file():
        return path
    from app.core.sim import SimConfig, simulate_survey

    print(f"simulating {pairs} pairs into {path} (once) ...", file=sys.stderr, flush=True)
    return simulate_survey(
        path,
        SimConfig(pairs=pairs, seed=1, calibration_images=0, name="bench", **config),  # type: ignore[arg-type]
    )


class Database:
    """A PostgreSQL database of this run's own, or the one at `reuse` (kept)."""

    def __init__(self, keep: bool = False, reuse: str | None = None) -> None:
        self.name = f"knots_bench_{os.getpid()}_{secrets.token_hex(3)}"
        self.keep = keep or reuse is not None
        self.url = reuse or servers.create_database(self.name)
        upgrade_head(self.url)

    def __enter__(self) -> Database:
        return self

    def __exit__(self, *exc: object) -> None:
        engine_for.cache_clear()
        if self.keep:
            print(f"kept database {self.url}", file=sys.stderr)
        else:
            servers.drop_database(self.name)


def ingest(settings: Settings, bundle: Path) -> tuple[int, int, float]:
    """(survey id, pairs, seconds) of ingesting `bundle`."""
    start_s = time.perf_counter()
    with write_session(settings.db_url) as session:
        survey = ingest_bundle(session=session, settings=settings, path=bundle)
        n_pairs = len(session.execute(select(Pair.id).where(Pair.survey_id == survey.id)).all())
    return int(survey.id), n_pairs, time.perf_counter() - start_s  # type: ignore[arg-type]


# --- workers ------------------------------------------------------------------------------------------
def _wait_workers(queue: str, n: int, redis_url: str) -> None:
    import redis
    from rq import Queue, Worker

    connection = redis.Redis.from_url(redis_url)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if len(Worker.all(queue=Queue(queue, connection=connection))) >= n:
            return
        time.sleep(0.2)
    raise SystemExit(f"{n} workers did not register on {queue}")


def _chunk_timeline(settings: Settings, job_id: int, n_chunks: int, start_wall: float) -> str:
    """Where a run's time went, from the queue entries' start and end times: the wait for the first chunk,
    each worker's busy time and the gaps between its chunks, and the wait after the last one."""
    import redis
    from rq.job import Job as RQJob
    from rq.serializers import JSONSerializer

    assert settings.queue_url
    connection = redis.Redis.from_url(settings.queue_url)
    ids = [f"{settings.queue_name}-{job_id}-{chunk}-0" for chunk in range(n_chunks)]
    entries = [e for e in RQJob.fetch_many(ids, connection=connection, serializer=JSONSerializer) if e]
    with Session(engine_for(settings.db_url)) as session:
        job = session.get(Job, job_id)
        assert job is not None and job.finished_at is not None
        finished = job.finished_at.timestamp()
    by_worker: dict[str, list[tuple[float, ...]]] = {}
    for entry in entries:
        if entry.started_at and entry.ended_at:
            # RQ keeps naive UTC times.
            times = (entry.started_at, entry.ended_at)
            span = tuple(t.replace(tzinfo=t.tzinfo or UTC).timestamp() for t in times)
            by_worker.setdefault(entry.worker_name or "?", []).append(span)
    if not by_worker:
        return "no chunk timings (queue entries expired)"
    spans = sorted(s for v in by_worker.values() for s in v)
    parts = [f"first chunk after {spans[0][0] - start_wall:.2f} s"]
    for name, worker_spans in sorted(by_worker.items()):
        worker_spans.sort()
        busy = sum(end - begin for begin, end in worker_spans)
        gaps = [b[0] - a[1] for a, b in zip(worker_spans, worker_spans[1:], strict=False)]
        mean_ms, gap_ms = busy / len(worker_spans) * 1000, 1000 * sum(gaps) / max(1, len(gaps))
        parts.append(
            f"{name.rsplit('-', 1)[-1]}: {len(worker_spans)} chunks of {mean_ms:.0f} ms, "
            f"gaps {gap_ms:.0f} ms, last end {worker_spans[-1][1] - start_wall:.2f} s"
        )
    parts.append(f"job finished {finished - max(e for _, e in spans):.2f} s after the last chunk")
    return "; ".join(parts)


def _run_autolabel(settings: Settings, survey_id: int) -> tuple[float, int]:
    from app.jobs.rq_executor import RQExecutor

    with write_session(settings.db_url) as session:
        job = Job(kind=JobKind.autolabel, survey_id=survey_id, params={"preset": "default", "params": {}})
        session.add(job)
        session.commit()
        job_id = job.id
    executor = RQExecutor(settings)
    start_s, start_wall = time.perf_counter(), time.time()
    executor.start()
    executor.submit(job_id)  # type: ignore[arg-type]
    try:
        # One held connection and one column: the poll must not take CPU from the workers it measures (an ORM
        # session per poll, 20 a second, cost this process 2-3% of a core).
        with engine_for(settings.db_url).connect() as connection:
            status = select(Job.status).where(Job.id == job_id)  # type: ignore[arg-type]
            while connection.execute(status).scalar_one() not in FINISHED:
                connection.rollback()  # a fresh snapshot for the next poll
                time.sleep(0.05)
    finally:
        executor.shutdown()
    with Session(engine_for(settings.db_url)) as session:
        row = session.get(Job, job_id)
        assert row is not None
    elapsed_s = time.perf_counter() - start_s
    if row.status != "done":
        raise SystemExit(f"the auto-label job ended {row.status}: {row.error}")
    n_chunks = -(-row.total // settings.chunk_pairs)
    print(f"    {_chunk_timeline(settings, job_id, n_chunks, start_wall)}", file=sys.stderr, flush=True)  # type: ignore[arg-type]
    return elapsed_s, row.total


def _postgres_cpu_s(database: str) -> float:
    """CPU seconds of the PostgreSQL backends serving `database` (they show it in their process title)."""
    total = 0.0
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and f" {database} ".encode() in (proc / "cmdline").read_bytes():
                total += _cpu_s(int(proc.name))
        except OSError:
            continue  # ended meanwhile, or not ours to read
    return total


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (Linux)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def bench_workers(args: argparse.Namespace) -> None:
    bundle = simulated(Path(tempfile.gettempdir()) / f"knots-bench-bundle-{args.pairs}", args.pairs)
    with Database(args.keep) as db, tempfile.TemporaryDirectory(prefix="knots-bench-") as tmp:
        queue = db.name
        settings = Settings(
            data_dir=Path(tmp) / "data", database_url=db.url, queue_url=args.redis, queue_name=queue
        )
        settings.ensure_dirs()
        survey_id, n_pairs, _ = ingest(settings, bundle)
        env = {"KNOTS_DATABASE_URL": db.url, "KNOTS_QUEUE_URL": args.redis, "KNOTS_QUEUE_NAME": queue}
        rates: dict[int, list[float]] = {1: [], 2: []}
        try:
            for _ in range(args.repeats):
                for n_workers in (1, 2):
                    workers = [
                        servers.start_worker(env, Path(tmp) / f"worker-{i}.log", f"{queue}-{n_workers}-{i}")
                        for i in range(n_workers)
                    ]
                    try:
                        _wait_workers(queue, n_workers, args.redis)
                        cpu_before_s = sum(_cpu_s(w.pid) for w in workers)
                        own_before_s = _cpu_s(os.getpid())
                        pg_before_s = _postgres_cpu_s(db.name)
                        elapsed_s, total = _run_autolabel(settings, survey_id)
                        cpu_s = sum(_cpu_s(w.pid) for w in workers) - cpu_before_s
                        own_s = _cpu_s(os.getpid()) - own_before_s
                        # Backends that ended during the run are missed; the workers' stay connected.
                        pg_s = _postgres_cpu_s(db.name) - pg_before_s
                    finally:
                        for worker in workers:
                            servers.stop_worker(worker)
                    rates[n_workers].append(total / elapsed_s)
                    print(
                        f"  {n_workers} worker(s): {total} pairs in {elapsed_s:.1f} s = "
                        f"{total / elapsed_s:.1f} pairs/s; the workers' CPU time {cpu_s:.1f} s, "
                        f"{cpu_s / elapsed_s:.2f} cores busy; the dispatcher's (and this poller's) "
                        f"{own_s:.2f} s, PostgreSQL's {pg_s:.2f} s (load {os.getloadavg()[0]:.1f})",
                        file=sys.stderr,
                        flush=True,
                    )
        finally:
            servers.delete_queue_keys(queue)
    one, two = rates[1], rates[2]
    ratios = [b / a for a, b in zip(one, two, strict=True)]
    print(
        f"auto-label on RQ workers, {n_pairs} pairs, chunks of {settings.chunk_pairs}, {args.repeats} rounds:"
    )
    print(f"  1 worker:  {min(one):.1f}-{max(one):.1f} pairs/s")
    print(f"  2 workers: {min(two):.1f}-{max(two):.1f} pairs/s")
    print(f"  2 workers / 1 worker per round: {', '.join(f'{r:.2f}x' for r in ratios)} (target >= 1.8x)")
    print(f"  load average (1 min) at the end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")


# --- chunks -------------------------------------------------------------------------------------------
def bench_chunks(args: argparse.Namespace) -> None:
    """Where an auto-label chunk's time goes (its fixed cost against its per-pair work), for each chunk
    size, running `AutolabelTask.run_chunk` here (no queue) on the workers' benchmark bundle."""
    from sqlalchemy import delete

    from app.jobs.base import ChunkSpec
    from app.jobs.tasks import autolabel as task_module
    from app.models import JobChunk, JobStatus

    phases: dict[str, float] = {}

    def timed(name: str, function: Any) -> Any:
        def wrapper(*a: Any, **k: Any) -> Any:
            start_s = time.perf_counter()
            try:
                return function(*a, **k)
            finally:
                phases[name] = phases.get(name, 0.0) + time.perf_counter() - start_s

        return wrapper

    names = (
        "chunk_may_run",
        "optical_boxes_by_pair",
        "read_grey",
        "compute_transfer",
        "claim_chunk",
        "write_transfers",
        "record_progress",
    )
    for name in names:
        setattr(task_module, name, timed(name, getattr(task_module, name)))
    task = task_module.TASK
    bundle = simulated(Path(tempfile.gettempdir()) / f"knots-bench-bundle-{args.pairs}", args.pairs)
    with Database(args.keep) as db, tempfile.TemporaryDirectory(prefix="knots-bench-") as tmp:
        settings = Settings(data_dir=Path(tmp) / "data", database_url=db.url)
        settings.ensure_dirs()
        survey_id, _, _ = ingest(settings, bundle)
        with write_session(db.url) as session:
            job = Job(
                kind=JobKind.autolabel,
                survey_id=survey_id,
                params={"preset": "default", "params": {}},
                status=JobStatus.running,
            )
            session.add(job)
            session.commit()
            plan, context = task.plan(session=session, job=job), task.prepare(session=session, job=job)
            session.commit()
            job_id = int(job.id)  # type: ignore[arg-type]
        print(f"auto-label chunks of {len(plan)} pairs, in this process (ms per chunk):")
        for size in [int(v) for v in args.chunk_pairs.split(",")]:
            with write_session(db.url) as session:
                session.execute(delete(JobChunk))
                session.commit()
            phases.clear()
            start_s = time.perf_counter()
            chunks = [plan[i : i + size] for i in range(0, len(plan), size)]
            for index, ids in enumerate(chunks):
                task.run_chunk(
                    ChunkSpec(db.url, str(settings.data_dir.resolve()), job_id, index, ids, context)
                )
            total_s = time.perf_counter() - start_s
            per_chunk = {k: 1000 * v / len(chunks) for k, v in phases.items()}
            other_ms = 1000 * total_s / len(chunks) - sum(per_chunk.values())
            print(
                f"  {size} pairs: {len(plan) / total_s:.1f} pairs/s; "
                + ", ".join(f"{k} {v:.1f}" for k, v in per_chunk.items())
                + f", the rest {other_ms:.1f} (load {os.getloadavg()[0]:.1f})",
                flush=True,
            )


# --- survey -------------------------------------------------------------------------------------------
def _percentiles(values: list[float]) -> str:
    return f"p50 {np.percentile(values, 50):.1f} ms, p95 {np.percentile(values, 95):.1f} ms, n={len(values)}"


def bench_survey(args: argparse.Namespace) -> None:
    from tests.scale.rows import generate_survey

    bundle = simulated(Path(tempfile.gettempdir()) / "knots-bench-bundle-20", 20)
    with Database(args.keep, args.reuse) as db, tempfile.TemporaryDirectory(prefix="knots-bench-") as tmp:
        settings = Settings(data_dir=Path(tmp) / "data", database_url=db.url)
        settings.ensure_dirs()
        if args.reuse:
            # The generated survey is the largest; the list, detail and dashboard read no image files.
            with engine_for(db.url).connect() as connection:
                survey_id, args.pairs = connection.execute(
                    text("SELECT survey_id, count(*) FROM pair GROUP BY survey_id ORDER BY 2 DESC LIMIT 1")
                ).one()
            print(f"reusing survey {survey_id} of {args.pairs} pairs in {db.url}", flush=True)
        else:
            template_id, _, _ = ingest(settings, bundle)
            start_s = time.perf_counter()
            with engine_for(db.url, immediate=True).begin() as connection:
                survey_id = generate_survey(
                    connection,
                    template_survey_id=template_id,
                    n_pairs=args.pairs,
                    reference_every=max(1, args.pairs // args.reference_pairs),
                    name=f"{args.pairs} pairs",
                )
            generate_s = time.perf_counter() - start_s
        with engine_for(db.url).connect() as connection:
            if not args.reuse:
                connection.execution_options(isolation_level="AUTOCOMMIT").exec_driver_sql("VACUUM ANALYZE")
            counts = connection.execute(
                text(
                    "SELECT (SELECT count(*) FROM pair), (SELECT count(*) FROM box), "
                    "(SELECT count(*) FROM pair WHERE survey_id = :s AND n_manual > 0)"
                ),
                {"s": survey_id},
            ).one()
        if not args.reuse:
            analyse_s = time.perf_counter() - start_s - generate_s
            print(
                f"generated {counts[0]} pairs, {counts[1]} boxes ({counts[2]} reference pairs) "
                f"in {generate_s:.0f} s "
                f"(+ VACUUM ANALYZE {analyse_s:.0f} s)",
                flush=True,
            )
        latency, dashboard_ms, survey_list_ms = _serve_and_measure(settings, survey_id, args)
    print(f"survey of {args.pairs} pairs on PostgreSQL, {args.clients} clients for {args.duration_s:.0f} s:")
    for kind, values in latency.items():
        print(f"  {kind:46s} {_percentiles(values)}")
    print(
        f"  dashboard ({counts[2]} reference pairs): {', '.join(f'{v:.0f}' for v in dashboard_ms)} ms "
        "(target < 1000 ms)"
    )
    print(f"  survey list (every survey with its counts): {', '.join(f'{v:.0f}' for v in survey_list_ms)} ms")
    print(f"  load average (1 min) at the end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")


def _serve_and_measure(
    settings: Settings, survey_id: int, args: argparse.Namespace
) -> tuple[dict[str, list[float]], list[float], list[float]]:
    import random
    import threading

    from bench_server import start_api_server, stop_api_server

    env = {"KNOTS_DATA_DIR": str(settings.data_dir), "KNOTS_DATABASE_URL": settings.db_url}
    server, base = start_api_server(env, survey_id, web_workers=2, ready_timeout_s=5)
    try:
        n = args.pairs
        rng = random.Random(5)
        filters = [
            {"status": "unreviewed"},
            {"has_manual": "true"},
            {"iou_below": 0.5},
            {"label": "pot"},
            {"disagree": "true"},
            {"status": "reviewed", "label": "pan"},
        ]
        with httpx.Client(base_url=base, timeout=60) as probe:
            url = f"/api/surveys/{survey_id}/pairs"
            first_id = probe.get(url, params={"limit": 1}).json()["data"][0]["id"]
            # Deep pages: the next page after a page somewhere in the survey (t_from), with a filter or
            # without; such a page carries the first page's count in its cursor and counts nothing.
            deep: list[dict[str, object]] = []
            for i in range(24):
                params = (dict(filters[i % len(filters)]) if i % 2 else {}) | {
                    "limit": 100,
                    "t_from": 1000.0 + rng.randrange(n) * 0.1,
                }
                page = probe.get(url, params=params).json()
                if page["next_cursor"]:
                    deep.append(params | {"cursor": page["next_cursor"]})
            dashboard_ms, survey_list_ms = [], []
            for _ in range(3):
                for path, times in (
                    (f"/api/surveys/{survey_id}/dashboard", dashboard_ms),
                    ("/api/surveys", survey_list_ms),
                ):
                    start_s = time.perf_counter()
                    response = probe.get(path)
                    times.append((time.perf_counter() - start_s) * 1000)
                    if response.status_code != 200:
                        raise SystemExit(f"{path} answered {response.status_code}: {response.text[:300]}")
        timings: dict[str, list[float]] = {
            "pair list, filtered page 1": [],
            "pair list, deep page (filtered or not)": [],
            "pair list, time range": [],
            "pair detail": [],
        }
        # The server's own time per request (its Server-Timing header), apart from queueing for a core.
        server_ms: dict[str, list[float]] = {kind: [] for kind in timings}
        lock = threading.Lock()
        stop_at = time.monotonic() + args.duration_s

        def client(seed: int) -> None:
            local = random.Random(seed)
            with httpx.Client(base_url=base, timeout=30) as http:
                while time.monotonic() < stop_at:
                    roll = local.random()
                    url = f"/api/surveys/{survey_id}/pairs"
                    if roll < 0.25:
                        kind, params = (
                            "pair list, filtered page 1",
                            dict(local.choice(filters)) | {"limit": 100},
                        )
                    elif roll < 0.4:
                        kind, params = "pair list, deep page (filtered or not)", dict(local.choice(deep))
                    elif roll < 0.5:
                        at = 1000.0 + local.randrange(n) * 0.1
                        kind, params = "pair list, time range", {"limit": 100, "t_from": at, "t_to": at + 60}
                    else:
                        kind, params = "pair detail", {}
                        url = f"/api/pairs/{first_id + local.randrange(n)}"
                    start_s = time.perf_counter()
                    response = http.get(url, params=params)
                    elapsed_ms = (time.perf_counter() - start_s) * 1000
                    if response.status_code != 200:
                        raise SystemExit(
                            f"{url} {params} answered {response.status_code}: {response.text[:200]}"
                        )
                    served = response.headers.get("server-timing", "").partition("dur=")[2]
                    with lock:
                        timings[kind].append(elapsed_ms)
                        if served:
                            server_ms[kind].append(float(served))

        threads = [threading.Thread(target=client, args=(i,)) for i in range(args.clients)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    finally:
        stop_api_server(server)
    for kind in list(timings):
        timings[f"{kind} (server's own time)"] = server_ms[kind]
    return timings, dashboard_ms, survey_list_ms


# --- ingest -------------------------------------------------------------------------------------------
def replicated_bundle(path: Path, pairs: int) -> Path:
    """A bundle of `pairs` pairs made from a simulated 100-pair one (small frames): every frame is a
    re-encoded copy with one pixel changed, so every file is distinct (nothing is deduplicated)."""
    if (path / "survey.json").is_file():
        return path
    import csv

    import cv2

    source = simulated(Path(tempfile.gettempdir()) / "knots-bench-bundle-100-small", 100, **SIM_SMALL)
    print(f"writing {pairs} pairs into {path} (once) ...", file=sys.stderr, flush=True)
    partial = path.with_name(path.name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    for name in ("survey.json", "camera.json", "sonar.json"):
        (partial / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(source / name, partial / name)
    for folder in ("optical", "sonar"):
        rows = list(csv.DictReader((source / folder / "frames.csv").open()))
        rows.sort(key=lambda r: float(r["timestamp"]))
        (partial / folder).mkdir(parents=True)
        (partial / "labels" / folder).mkdir(parents=True, exist_ok=True)
        images = [cv2.imread(str(source / folder / r["file"]), cv2.IMREAD_UNCHANGED) for r in rows]
        labels = [source / "labels" / folder / (Path(r["file"]).stem + ".txt") for r in rows]
        per_sonar = len(rows) / 100  # optical frames run faster than sonar ones
        n = int(round(pairs * per_sonar))
        lines = ["file,timestamp"]
        for i in range(n):
            k = i % len(rows)
            image = images[k].copy()
            flat = image.reshape(-1)
            flat[i % flat.size] ^= 1 + (i // flat.size) % 255  # a distinct file per copy
            ext = Path(rows[k]["file"]).suffix
            name = f"f_{i:06d}{ext}"
            cv2.imwrite(str(partial / folder / name), image)
            lines.append(f"{name},{10.0 + i / per_sonar * 0.1:.6f}")
            if labels[k].is_file():
                shutil.copy(labels[k], partial / "labels" / folder / f"f_{i:06d}.txt")
        (partial / folder / "frames.csv").write_text("\n".join(lines) + "\n")
    partial.rename(path)
    return path


def bench_ingest(args: argparse.Namespace) -> None:
    bundle = replicated_bundle(
        Path(tempfile.gettempdir()) / f"knots-bench-bundle-{args.pairs}-replicated", args.pairs
    )
    rates = []
    for _ in range(args.repeats):
        with Database(args.keep) as db, tempfile.TemporaryDirectory(prefix="knots-bench-") as tmp:
            settings = Settings(data_dir=Path(tmp) / "data", database_url=db.url)
            settings.ensure_dirs()
            _, n_pairs, elapsed_s = ingest(settings, bundle)
            rates.append(n_pairs / elapsed_s)
            print(
                f"  {n_pairs} pairs in {elapsed_s:.1f} s = {rates[-1]:.0f} pairs/s",
                file=sys.stderr,
                flush=True,
            )
    print(
        f"ingest into PostgreSQL, {n_pairs} pairs ({SIM_SMALL['n_beams']}x{SIM_SMALL['n_ranges']} sonar PNG, "
        f"{SIM_SMALL['optical_width']}x{SIM_SMALL['optical_height']} optical JPEG): "
        f"{min(rates):.0f}-{max(rates):.0f} pairs/s over {len(rates)} runs (target >= 100), "
        f"median {statistics.median(rates):.0f}"
    )
    print(f"  load average (1 min) at the end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=("workers", "survey", "ingest", "chunks"))
    parser.add_argument("--pairs", type=int, default=None)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--reference-pairs", type=int, default=20_000)
    parser.add_argument("--clients", type=int, default=4)
    parser.add_argument("--duration-s", type=float, default=20.0)
    parser.add_argument(
        "--postgres", default=servers.POSTGRES_URL, help="a server where this may create databases"
    )
    parser.add_argument("--redis", default=servers.REDIS_URL)
    parser.add_argument("--keep", action="store_true", help="keep the database (prints its URL)")
    parser.add_argument("--chunk-pairs", default="10,25,50", help="chunks: the chunk sizes to time")
    parser.add_argument("--reuse", metavar="URL", help="survey: measure the database a --keep run left")
    args = parser.parse_args()
    servers.POSTGRES_URL = args.postgres
    servers.check_servers()
    if args.what == "workers":
        args.pairs = args.pairs or 300
        bench_workers(args)
    elif args.what == "chunks":
        args.pairs = args.pairs or 300
        bench_chunks(args)
    elif args.what == "survey":
        args.pairs = args.pairs or 1_000_000
        bench_survey(args)
    else:
        args.pairs = args.pairs or 10_000
        bench_ingest(args)


if __name__ == "__main__":
    main()
