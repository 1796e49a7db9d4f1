"""Server export job speed: a 10,000-pair survey exported as polar YOLO, end to end (pairs/s).

The survey's rows reuse the frames of a small simulated survey (as benchmarks/bench_server.py does for
its 20,000-pair survey), so the images are few but every pair is a database row, a hard link, a label
file and a zip entry. The time covers planning the split, the chunks (in the job's worker processes),
data.yaml and packing the .zip.
Run: .venv/bin/python benchmarks/bench_export_job.py [--pairs 10000] [--chunk-pairs 500] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_server import build_big_survey, run_job  # noqa: E402
from sqlmodel import Session  # noqa: E402

from app.config import Settings, get_settings  # noqa: E402
from app.db import engine_for  # noqa: E402
from app.migrate import upgrade_head  # noqa: E402
from app.models import Job, JobKind  # noqa: E402
from app.services.ingest import ingest_bundle  # noqa: E402


def run_export(settings: Settings, survey_id: int, params: dict) -> tuple[float, dict]:  # type: ignore[type-arg]
    from app.jobs.tasks.export import TASK

    with Session(engine_for(settings.db_url)) as session:
        params = TASK.validate(session=session, survey_id=survey_id, params=params)
    return run_job(settings, Job(kind=JobKind.export, survey_id=survey_id, params=params), "export")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--pairs", type=int, default=10_000)
    parser.add_argument("--chunk-pairs", type=int, default=500)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    from app.core.sim.config import SimConfig
    from app.core.sim.survey import simulate_survey

    root = Path(tempfile.mkdtemp(prefix="knots-bench-export-job-"))
    os.environ["KNOTS_DATA_DIR"] = str(root / "data")
    get_settings.cache_clear()
    settings = get_settings()  # the job's finish step reads the same settings
    settings.ensure_dirs()
    upgrade_head(settings.db_url)
    bundle = simulate_survey(root / "bundle", SimConfig(pairs=40, seed=1, n_beams=128, n_ranges=400,
                                                       calibration_images=0, manual_fraction=0.5,
                                                       name="export benchmark"))
    with Session(engine_for(settings.db_url, immediate=True)) as session:
        source = ingest_bundle(session=session, settings=settings, path=bundle)
        source_id = int(source.id)  # type: ignore[arg-type]
    survey_id = build_big_survey(settings, source_id, args.pairs)
    rate, result = run_export(settings, survey_id, {"format": "yolo", "boxes": "reviewed_else_auto",
                                                     "chunk_pairs": args.chunk_pairs})
    out = {"pairs": args.pairs, "chunk_pairs": args.chunk_pairs, "export_job_pairs_per_s": round(rate, 1),
           "zip_mb": round(result["size_bytes"] / 1e6, 1), "splits": result.get("splits")}
    print(json.dumps(out) if args.json else "\n".join(f"{k:24s} {v}" for k, v in out.items()))


if __name__ == "__main__":
    main()
