"""Auto-label job: the KnOTS transfer over a survey's pairs (or some), writing `auto` sonar boxes."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sqlalchemy import func, select
from sqlmodel import Session, col

from app.core.geometry import SonarSpec
from app.core.optics import CameraModel
from app.core.params import TransferParams
from app.db import engine_for
from app.image_store import ImageStore
from app.jobs.base import ChunkSpec, check_survey_and_params, chunk_may_run, claim_chunk, record_progress
from app.jobs.tasks.schemas import AutolabelParams, filters_dict, parse_params
from app.models import Box, BoxSource, Job, Pair, SonarFrame, Survey, TransferOutcome
from app.services.autolabel import (
    compute_transfer,
    optical_boxes_by_pair,
    optical_sources,
    param_set_id,
    read_grey,
    resolve_params,
    write_transfers,
)
from app.services.errors import NotFoundError
from app.services.pairs import PairFilters, filtered_pair_ids

PARAM_KEYS = {"preset", "params", "filters", "pair_ids", "optical_source", "chunk_pairs"}


class AutolabelTask:
    def validate(self, *, session: Session, survey_id: int | None, params: dict[str, Any]) -> dict[str, Any]:
        check_survey_and_params(
            session=session,
            survey_id=survey_id,
            params=params,
            allowed=PARAM_KEYS,
            job_name="an auto-label job",
        )
        assert survey_id is not None  # check_survey_and_params refuses a missing survey
        p = parse_params(AutolabelParams, params)
        transfer_params = resolve_params(p.preset, p.params)
        filters = filters_dict(p.filters)
        PairFilters.from_dict(filters)
        optical_sources(session=session, survey_id=survey_id, choice=p.optical_source)
        # Store the full parameter set, so the job row says exactly what produced its boxes.
        return p.model_dump(exclude_none=True, exclude={"filters"}) | {
            "filters": filters,
            "params": p.params or {},
            "resolved": transfer_params.to_dict(),
        }

    def plan(self, *, session: Session, job: Job) -> list[int]:
        assert job.survey_id is not None
        ids = filtered_pair_ids(
            session=session, survey_id=job.survey_id, filters=PairFilters.from_dict(job.params.get("filters"))
        )
        wanted = job.params.get("pair_ids")
        if wanted is not None:
            keep = set(wanted)
            ids = [i for i in ids if i in keep]
        return ids

    def prepare(self, *, session: Session, job: Job) -> dict[str, Any]:
        assert job.survey_id is not None
        survey = session.get(Survey, job.survey_id)
        if survey is None:
            raise NotFoundError(f"survey {job.survey_id} was deleted")
        preset_name = job.params.get("preset", "default")
        params = resolve_params(preset_name, job.params.get("params"), class_sizes_m=survey.class_sizes_m)
        sources = optical_sources(
            session=session,
            survey_id=survey.id,  # type: ignore[arg-type]
            choice=job.params.get("optical_source", "auto"),
        )
        return {
            "survey_id": survey.id,
            "sonar": survey.sonar,
            "n_ranges": survey.sonar_height,
            "camera": survey.camera,
            "params": params.to_dict(),
            "preset": preset_name,
            "param_set_id": param_set_id(session=session, preset_name=preset_name, params=params),
            "sources": [s.value for s in sources],
        }

    def run_chunk(self, spec: ChunkSpec) -> None:
        ctx = spec.context
        engine = engine_for(spec.db_url, immediate=True)
        read_engine = engine_for(spec.db_url)
        geometry = SonarSpec.from_json(ctx["sonar"]).geometry(ctx["n_ranges"])
        camera = CameraModel.from_json(ctx["camera"])
        params = TransferParams.from_dict(ctx["params"])
        store = ImageStore(Path(spec.data_dir) / "store")
        with Session(read_engine) as session:
            if not chunk_may_run(session, spec.job_id):
                from app.jobs.base import ChunkSkipped

                raise ChunkSkipped("job no longer running")
            frames = dict(
                session.execute(
                    select(col(Pair.id), col(SonarFrame.sha256) + "|" + col(SonarFrame.ext))
                    .join(SonarFrame, col(SonarFrame.id) == Pair.sonar_frame_id)
                    .where(col(Pair.id).in_(spec.item_ids))
                ).all()
            )
            optical = optical_boxes_by_pair(
                session=session, pair_ids=spec.item_ids, sources=[BoxSource(s) for s in ctx["sources"]]
            )
            for boxes in optical.values():
                for box in boxes:
                    session.expunge(box)
        results = []
        for pair_id in spec.item_ids:
            if pair_id not in frames:
                continue  # the pair was deleted meanwhile
            sha, ext = frames[pair_id].split("|")
            image = read_grey(store.path(sha, ext))
            results.append(
                compute_transfer(
                    pair_id=pair_id,
                    sonar_image=image,
                    geometry=geometry,
                    camera=camera,
                    optical=optical.get(pair_id, []),
                    params=params,
                )
            )
        # One transaction: the chunk's mark, every pair's boxes, and the job's progress.
        with Session(engine) as session:
            claim_chunk(session, spec)
            write_transfers(
                session=session,
                survey_id=ctx["survey_id"],
                geometry=geometry,
                results=results,
                job_id=spec.job_id,
                param_set=ctx["param_set_id"],
            )
            record_progress(session, spec.job_id, len(spec.item_ids))
            session.commit()

    def finish(self, *, session: Session, job: Job) -> dict[str, Any]:
        n_boxes = session.execute(
            select(func.count())
            .select_from(Box)
            .where(col(Box.job_id) == job.id, col(Box.source) == BoxSource.auto)
        ).scalar()
        n_misses = session.execute(
            select(func.count())
            .select_from(TransferOutcome)
            .where(col(TransferOutcome.job_id) == job.id, col(TransferOutcome.reason).is_not(None))
        ).scalar()
        return {
            "pairs": job.total,
            "auto_boxes": int(n_boxes or 0),
            "misses": int(n_misses or 0),
            "preset": job.params.get("preset", "default"),
            "params": job.params.get("resolved"),
        }


TASK = AutolabelTask()
