"""Server speed: ingest pairs/s and auto-label pairs/s on a simulated 1,000-pair bundle, and pair list /
pair detail latency (p50, p95) with 8 concurrent clients on loopback against a 20,000-pair survey.

Targets (issue 4): ingest >= 100 pairs/s, auto-label >= 40 pairs/s end to end (decoding and database
writes included), list and detail p95 < 50 ms with 8 clients.
Run: .venv/bin/python benchmarks/bench_server.py [--pairs 1000] [--big-pairs 20000] [--bundle DIR] [--json]
The simulated bundle is kept in --bundle (default: a cache folder under /tmp) and reused by later runs.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import httpx  # noqa: E402
import numpy as np  # noqa: E402
from sqlalchemy import insert, select  # noqa: E402
from sqlmodel import Session  # noqa: E402

from app.config import Settings  # noqa: E402
from app.db import engine_for  # noqa: E402
from app.jobs.runner import FINISHED, LocalExecutor  # noqa: E402
from app.migrate import upgrade_head  # noqa: E402
from app.models import Box, Job, JobKind, LabelClass, OpticalFrame, Pair, SonarFrame, Survey, utcnow  # noqa: E402
from app.services.ingest import ingest_bundle  # noqa: E402

N_CLIENTS = 8


def simulated_bundle(path: Path, pairs: int) -> Path:
    if (path / "survey.json").is_file():
        return path
    from app.core.sim.config import SimConfig
    from app.core.sim.survey import simulate_survey

    print(f"simulating {pairs} pairs into {path} (once) ...", file=sys.stderr)
    return simulate_survey(path, SimConfig(pairs=pairs, seed=1, name="benchmark survey"))


def bench_ingest(settings: Settings, bundle: Path) -> tuple[int, float]:
    engine = engine_for(settings.db_url, immediate=True)
    start_s = time.perf_counter()
    with Session(engine) as session:
        survey = ingest_bundle(session=session, settings=settings, path=bundle)
        n_pairs = session.execute(select(Pair.id).where(Pair.survey_id == survey.id)).scalars().all()
    elapsed_s = time.perf_counter() - start_s
    return int(survey.id), len(n_pairs) / elapsed_s  # type: ignore[arg-type]


def run_job(settings: Settings, job: Job, what: str) -> tuple[float, dict]:  # type: ignore[type-arg]
    """Store `job`, run it on a local executor to its end, and answer items/s and its result."""
    engine = engine_for(settings.db_url, immediate=True)
    with Session(engine) as session:
        session.add(job)
        session.commit()
        job_id = job.id
    executor = LocalExecutor(settings)
    start_s = time.perf_counter()
    executor.start()
    executor.submit(job_id)  # type: ignore[arg-type]
    try:
        while True:
            with Session(engine_for(settings.db_url)) as session:
                row = session.get(Job, job_id)
                assert row is not None
                if row.status in FINISHED:
                    break
            time.sleep(0.05)
        elapsed_s = time.perf_counter() - start_s
    finally:
        executor.shutdown()
    if row.status != "done":
        raise SystemExit(f"{what} job ended {row.status}: {row.error}")
    return row.total / elapsed_s, dict(row.result or {})


def bench_autolabel(settings: Settings, survey_id: int) -> tuple[float, dict]:  # type: ignore[type-arg]
    job = Job(kind=JobKind.autolabel, survey_id=survey_id, params={"preset": "default", "params": {}})
    return run_job(settings, job, "auto-label")


def build_big_survey(settings: Settings, source_survey_id: int, n_pairs: int) -> int:
    """A survey of `n_pairs` pairs reusing the stored frames of a real one (rows only; images shared)."""
    engine = engine_for(settings.db_url, immediate=True)
    rng = random.Random(3)
    with Session(engine) as session:
        source = session.get(Survey, source_survey_id)
        assert source is not None
        survey = Survey(
            name=f"{n_pairs} pairs",
            max_gap_s=source.max_gap_s,
            sonar=source.sonar,
            camera=source.camera,
            sensor={},
            sonar_width=source.sonar_width,
            sonar_height=source.sonar_height,
            optical_width=source.optical_width,
            optical_height=source.optical_height,
            mean_gap_s=source.mean_gap_s,
        )
        session.add(survey)
        session.flush()
        sid = survey.id
        session.execute(
            insert(LabelClass),
            [{"survey_id": sid, "position": i, "name": c} for i, c in enumerate(["person", "pot", "pan"])],
        )
        src_pairs = session.execute(select(Pair).where(Pair.survey_id == source_survey_id)).scalars().all()
        src_boxes = session.execute(select(Box).where(Box.survey_id == source_survey_id)).scalars().all()
        by_pair: dict[int, list[Box]] = {}
        for box in src_boxes:
            by_pair.setdefault(box.pair_id, []).append(box)
        frame_cols = ("sha256", "ext", "width", "height", "size_bytes", "file")
        sonar_src = {
            f.id: f
            for f in session.execute(
                select(SonarFrame).where(SonarFrame.survey_id == source_survey_id)
            ).scalars()
        }
        optical_src = {
            f.id: f
            for f in session.execute(
                select(OpticalFrame).where(OpticalFrame.survey_id == source_survey_id)
            ).scalars()
        }
        sonar_rows, optical_rows, pair_rows = [], [], []
        for i in range(n_pairs):
            src = src_pairs[i % len(src_pairs)]
            s_frame, o_frame = sonar_src[src.sonar_frame_id], optical_src[src.optical_frame_id]
            t_s = 1000.0 + i * 0.1
            sonar_rows.append(
                {"survey_id": sid, "position": i, "timestamp_s": t_s}
                | {c: getattr(s_frame, c) for c in frame_cols}
            )
            optical_rows.append(
                {"survey_id": sid, "position": i, "timestamp_s": t_s + src.gap_s}
                | {c: getattr(o_frame, c) for c in frame_cols}
            )
        sonar_ids = list(
            session.execute(
                insert(SonarFrame).returning(SonarFrame.id, sort_by_parameter_order=True), sonar_rows
            ).scalars()
        )
        optical_ids = list(
            session.execute(
                insert(OpticalFrame).returning(OpticalFrame.id, sort_by_parameter_order=True), optical_rows
            ).scalars()
        )
        statuses = ["unreviewed"] * 6 + ["reviewed", "skipped"]
        for i in range(n_pairs):
            src = src_pairs[i % len(src_pairs)]
            pair_rows.append(
                {
                    "survey_id": sid,
                    "index": i,
                    "sonar_frame_id": sonar_ids[i],
                    "optical_frame_id": optical_ids[i],
                    "timestamp_s": 1000.0 + i * 0.1,
                    "gap_s": src.gap_s,
                    "status": rng.choice(statuses),
                    "no_object": False,
                    "version": 1,
                    "n_auto": src.n_auto,
                    "n_manual": src.n_manual,
                    "n_agree": src.n_agree,
                    "min_iou": src.min_iou,
                    "sonar_classes": src.sonar_classes,
                }
            )
        pair_ids = list(
            session.execute(
                insert(Pair).returning(Pair.id, sort_by_parameter_order=True), pair_rows
            ).scalars()
        )
        now = utcnow()
        box_rows = []
        for i, pair_id in enumerate(pair_ids):
            for box in by_pair.get(src_pairs[i % len(src_pairs)].id, []):
                box_rows.append(
                    {
                        "pair_id": pair_id,
                        "survey_id": sid,
                        "modality": box.modality,
                        "source": box.source,
                        "label": box.label,
                        "x0": box.x0,
                        "y0": box.y0,
                        "x1": box.x1,
                        "y1": box.y1,
                        "score": box.score,
                        "version": 1,
                        "created_at": now,
                        "updated_at": now,
                        "range_m_lo": box.range_m_lo,
                        "range_m_hi": box.range_m_hi,
                        "bearing_deg_lo": box.bearing_deg_lo,
                        "bearing_deg_hi": box.bearing_deg_hi,
                    }
                )
        for start in range(0, len(box_rows), 20_000):
            session.execute(insert(Box), box_rows[start : start + 20_000])
        session.commit()
        return int(sid)  # type: ignore[arg-type]


def start_api_server(
    env: dict[str, str], survey_id: int, web_workers: int, ready_timeout_s: float = 2
) -> tuple[subprocess.Popen[bytes], str]:
    """`knots serve` on a free loopback port without login (the benchmarks measure the API, not the
    sign-in) and without a job runner; returns the process and its URL once the survey answers."""
    port = _free_port()
    base = f"http://127.0.0.1:{port}"
    env = os.environ | {"KNOTS_RUN_JOBS": "false"} | env
    env.pop("KNOTS_QUEUE_URL", None)
    command = [sys.executable, "-m", "app.cli", "serve", "--port", str(port), "--no-auth"]
    server = subprocess.Popen(
        [*command, "--web-workers", str(web_workers)],
        env=env,
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    for _ in range(600):
        try:
            if httpx.get(f"{base}/api/surveys/{survey_id}", timeout=ready_timeout_s).status_code == 200:
                break
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    return server, base


def stop_api_server(server: subprocess.Popen[bytes]) -> None:
    os.killpg(server.pid, signal.SIGTERM)
    server.wait(timeout=30)


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def bench_latency(
    data_dir: Path, survey_id: int, duration_s: float, web_workers: int
) -> dict[str, dict[str, float]]:
    server, base = start_api_server({"KNOTS_DATA_DIR": str(data_dir)}, survey_id, web_workers)
    try:
        with httpx.Client(base_url=base) as probe:
            cursors = [None]
            page = probe.get(f"/api/surveys/{survey_id}/pairs", params={"limit": 100}).json()
            pair_ids = [p["id"] for p in page["data"]]
            while page["next_cursor"] and len(cursors) < 200:
                cursors.append(page["next_cursor"])
                page = probe.get(
                    f"/api/surveys/{survey_id}/pairs", params={"limit": 100, "cursor": page["next_cursor"]}
                ).json()
                pair_ids += [p["id"] for p in page["data"]]
        filters = [
            {},
            {"status": "unreviewed"},
            {"has_manual": "true"},
            {"iou_below": 0.5},
            {"label": "pot"},
            {"disagree": "true"},
            {"t_from": 1500, "t_to": 2500},
        ]
        timings: dict[str, list[float]] = {"list": [], "detail": []}
        # The server's own time per request (its Server-Timing header), apart from queueing for the CPU.
        server_ms: dict[str, list[float]] = {"list": [], "detail": []}
        lock = threading.Lock()
        stop_at = time.monotonic() + duration_s

        def client_loop(seed: int) -> None:
            rng = random.Random(seed)
            with httpx.Client(base_url=base, timeout=10) as http:
                while time.monotonic() < stop_at:
                    if rng.random() < 0.5:
                        params = dict(rng.choice(filters)) | {"limit": 100}
                        if not params.keys() - {"limit"}:
                            cursor = rng.choice(cursors)
                            if cursor:
                                params["cursor"] = cursor
                        kind, url = "list", f"/api/surveys/{survey_id}/pairs"
                    else:
                        params, kind, url = {}, "detail", f"/api/pairs/{rng.choice(pair_ids)}"
                    start_s = time.perf_counter()
                    response = http.get(url, params=params)
                    elapsed_ms = (time.perf_counter() - start_s) * 1000
                    if response.status_code != 200:
                        raise SystemExit(f"{url} answered {response.status_code}: {response.text[:200]}")
                    served_ms = _server_ms(response.headers.get("server-timing", ""))
                    with lock:
                        timings[kind].append(elapsed_ms)
                        if served_ms is not None:
                            server_ms[kind].append(served_ms)

        threads = [threading.Thread(target=client_loop, args=(i,)) for i in range(N_CLIENTS)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    finally:
        stop_api_server(server)
    out: dict[str, dict[str, float]] = {}
    for kind, values in timings.items():
        out[kind] = {
            "n": len(values),
            "p50_ms": float(np.percentile(values, 50)),
            "p95_ms": float(np.percentile(values, 95)),
        }
        if server_ms[kind]:
            out[kind] |= {
                "server_p50_ms": float(np.percentile(server_ms[kind], 50)),
                "server_p95_ms": float(np.percentile(server_ms[kind], 95)),
            }
    return out


def _server_ms(header: str) -> float | None:
    """The `dur` of a `Server-Timing: app;dur=12.3` header, in ms."""
    for part in header.split(";"):
        if part.strip().startswith("dur="):
            return float(part.strip()[4:])
    return None


def main() -> None:
    global N_CLIENTS
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=1000)
    parser.add_argument("--big-pairs", type=int, default=20_000)
    parser.add_argument("--duration-s", type=float, default=20.0)
    parser.add_argument("--bundle", type=Path, default=None)
    parser.add_argument("--clients", type=int, default=N_CLIENTS, help="clients of the latency run")
    parser.add_argument(
        "--web-workers", type=int, default=None, help="server processes (default: the server's setting)"
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    N_CLIENTS = args.clients
    bundle = simulated_bundle(
        args.bundle or Path(tempfile.gettempdir()) / f"knots-bench-bundle-{args.pairs}", args.pairs
    )
    with tempfile.TemporaryDirectory(prefix="knots-bench-") as tmp:
        settings = Settings(data_dir=Path(tmp) / "data")
        settings.ensure_dirs()
        upgrade_head(settings.db_url)
        survey_id, ingest_rate = bench_ingest(settings, bundle)
        print(f"ingest:     {ingest_rate:.1f} pairs/s", file=sys.stderr, flush=True)
        autolabel_rate, result = bench_autolabel(settings, survey_id)
        print(f"auto-label: {autolabel_rate:.1f} pairs/s", file=sys.stderr, flush=True)
        big_id = build_big_survey(settings, survey_id, args.big_pairs)
        web_workers = args.web_workers or settings.web_workers
        latency = bench_latency(settings.data_dir, big_id, args.duration_s, web_workers)
    out = {
        "cpu_count": os.cpu_count(),
        "load_average_1min": round(os.getloadavg()[0], 2),
        "workers": settings.workers,
        "pairs": args.pairs,
        "ingest_pairs_per_s": round(ingest_rate, 1),
        "autolabel_pairs_per_s": round(autolabel_rate, 1),
        "auto_boxes": result.get("auto_boxes"),
        "big_survey_pairs": args.big_pairs,
        "clients": N_CLIENTS,
        "web_workers": web_workers,
        "pair_list": latency["list"],
        "pair_detail": latency["detail"],
    }
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"ingest:     {out['ingest_pairs_per_s']:.1f} pairs/s ({args.pairs} pairs; target >= 100)")
    print(
        f"auto-label: {out['autolabel_pairs_per_s']:.1f} pairs/s end to end, {settings.workers} workers "
        "(target >= 40)"
    )
    for kind in ("list", "detail"):
        row = latency[kind]
        print(
            f"pair {kind:6s}: p50 {row['p50_ms']:.1f} ms, p95 {row['p95_ms']:.1f} ms, {row['n']} requests, "
            f"{N_CLIENTS} clients, {web_workers} web processes, {args.big_pairs} pairs (target p95 < 50 ms); "
            "server's own time "
            f"p50 {row.get('server_p50_ms', float('nan')):.1f} ms, "
            f"p95 {row.get('server_p95_ms', float('nan')):.1f} ms"
        )
    print(f"load average (1 min) at the end: {out['load_average_1min']} on {out['cpu_count']} cores")


if __name__ == "__main__":
    main()
