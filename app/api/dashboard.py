"""IOU dashboard: the paper's Table I, IOU histogram, IOU against range, review progress and the
confidence curve (share of bad automatic boxes met against share of pairs reviewed, least confident first).

Automatic boxes are measured against the manual sonar boxes of the reference pairs (reviewed
pairs, or pairs with manual boxes). `compare=paper,default` also re-runs the transfer with
those presets on the reference pairs (in memory, nothing stored) so two runs sit side by side.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from fastapi import APIRouter, Query
from fastapi.concurrency import run_in_threadpool
from sqlalchemy import func, or_
from sqlmodel import Session, col, select

from app.core import boxes as core_boxes
from app.core.errors import InputError
from app.core.geometry import SonarGeometry, SonarSpec
from app.core.metrics import ALL, iou_table, iou_values
from app.core.optics import CameraModel
from app.db import get_engine
from app.deps import SessionDep, SettingsDep
from app.models import Box, BoxSource, LabelClass, Modality, Pair, ReviewStatus, SonarFrame, Survey
from app.services.boxes import to_core
from app.services.confidence import PairCheck, bad_boxes, review_curve
from app.services.errors import NotFoundError
from app.store import ImageStore

router = APIRouter(tags=["dashboard"])
HIST_BINS = 10
MAX_COMPARE_PAIRS = 2000


def _classes(session: Session, survey_id: int) -> list[str]:
    query = (
        select(LabelClass.name).where(LabelClass.survey_id == survey_id).order_by(col(LabelClass.position))
    )
    return list(session.exec(query).all())


def _reference_pairs(session: Session, survey_id: int) -> list[int]:
    has_manual = select(Box.pair_id).where(
        Box.survey_id == survey_id, Box.modality == Modality.sonar, Box.source == BoxSource.manual
    )
    query = (
        select(Pair.id)
        .where(
            Pair.survey_id == survey_id,
            or_(col(Pair.status) == ReviewStatus.reviewed, col(Pair.id).in_(has_manual)),
        )
        .order_by(col(Pair.index))
    )
    return [pid for pid in session.exec(query).all() if pid is not None]


def _sonar_boxes(
    session: Session, pair_ids: Sequence[int], source: BoxSource
) -> dict[int, list[core_boxes.Box]]:
    out: dict[int, list[core_boxes.Box]] = {pid: [] for pid in pair_ids}
    for start in range(0, len(pair_ids), 500):
        chunk = list(pair_ids[start : start + 500])
        query = (
            select(Box)
            .where(col(Box.pair_id).in_(chunk), Box.modality == Modality.sonar, Box.source == source)
            .order_by(col(Box.pair_id), col(Box.id))
        )
        for box in session.exec(query):
            out[box.pair_id].append(to_core(box))
    return out


def _pair_checks(
    session: Session,
    pair_ids: Sequence[int],
    auto: dict[int, list[core_boxes.Box]],
    manual: dict[int, list[core_boxes.Box]],
) -> list[PairCheck]:
    """The reference pairs with their confidence and bad automatic boxes, for the curve."""
    confidence: dict[int, float | None] = {}
    for start in range(0, len(pair_ids), 500):
        chunk = list(pair_ids[start : start + 500])
        query = select(Pair.id, Pair.confidence).where(col(Pair.id).in_(chunk))
        confidence.update({pid: value for pid, value in session.exec(query) if pid is not None})
    return [PairCheck(p, confidence.get(p), len(auto[p]), bad_boxes(auto[p], manual[p])) for p in pair_ids]


def _geometry(survey: Survey) -> SonarGeometry | None:
    try:
        return SonarSpec.from_json(survey.sonar).geometry(survey.sonar_height or None)
    except InputError:
        return None


def _summary(
    frames: list[tuple[list[core_boxes.Box], list[core_boxes.Box]]],
    classes: list[str],
    geometry: SonarGeometry | None,
) -> dict[str, Any]:
    table = iou_table(frames, classes)
    values, extras = iou_values(frames)
    edges = [i / HIST_BINS for i in range(HIST_BINS + 1)]
    counts = {name: [0] * HIST_BINS for name in [*classes, ALL]}
    points = []
    for v in values:
        k = min(int(v.iou * HIST_BINS), HIST_BINS - 1)
        counts[ALL][k] += 1
        if v.label in counts:
            counts[v.label][k] += 1
        if geometry is not None:
            range_m = float(geometry.range_m_at((v.ref.y0 + v.ref.y1) / 2))
            points.append(
                {"cls": v.label, "iou": round(v.iou, 4), "range_m": round(range_m, 3), "frame": v.frame}
            )
    return {
        "table": table,
        "histogram": {"edges": edges, "counts": counts},
        "iou_vs_range": points,
        "n_false_positives": len(extras),
    }


def _progress(session: Session, survey_id: int) -> dict[str, int]:
    rows = session.exec(
        select(Pair.status, func.count()).where(Pair.survey_id == survey_id).group_by(col(Pair.status))
    ).all()
    counts = {str(getattr(s, "value", s)): int(n) for s, n in rows}
    total = sum(counts.values())
    return {
        "pairs": total,
        "reviewed": counts.get("reviewed", 0),
        "skipped": counts.get("skipped", 0),
        "unreviewed": counts.get("unreviewed", 0),
    }


def _rerun(
    session: Session, survey: Survey, pair_ids: list[int], preset_name: str, store: ImageStore
) -> dict[int, list[core_boxes.Box]]:
    """Automatic boxes of another preset for the reference pairs, computed in memory."""
    from app.services.autolabel import (
        compute_transfer,
        optical_boxes_by_pair,
        optical_sources,
        read_grey,
        resolve_params,
    )

    params = resolve_params(preset_name)
    geometry = SonarSpec.from_json(survey.sonar).geometry(survey.sonar_height)
    camera = CameraModel.from_json(survey.camera)
    sources = optical_sources(session=session, survey_id=survey.id)  # type: ignore[arg-type]
    optical = optical_boxes_by_pair(session=session, pair_ids=pair_ids, sources=sources)
    frames = {p.id: p.sonar_frame_id for p in session.exec(select(Pair).where(col(Pair.id).in_(pair_ids)))}
    out: dict[int, list[core_boxes.Box]] = {}
    for pid in pair_ids:
        sonar = session.get(SonarFrame, frames[pid])
        assert sonar is not None
        result = compute_transfer(
            pair_id=pid,
            sonar_image=read_grey(store.path(sonar.sha256, sonar.ext)),
            geometry=geometry,
            camera=camera,
            optical=optical[pid],
            params=params,
        )
        out[pid] = [
            core_boxes.Box(
                b["x0"], b["y0"], b["x1"], b["y1"], b.get("label", b.get("cls", "")), b.get("score")
            )
            for b in result.boxes
        ]
    return out


def survey_dashboard(
    session: Session, survey_id: int, compare: list[str], store: ImageStore
) -> dict[str, Any]:
    survey = session.get(Survey, survey_id)
    if survey is None:
        raise NotFoundError(f"survey {survey_id} not found")
    classes = _classes(session, survey_id)
    pair_ids = _reference_pairs(session, survey_id)
    manual = _sonar_boxes(session, pair_ids, BoxSource.manual)
    auto = _sonar_boxes(session, pair_ids, BoxSource.auto)
    geometry = _geometry(survey)
    frames = [(auto[p], manual[p]) for p in pair_ids]
    out = {
        "survey_id": survey_id,
        "name": survey.name,
        "classes": classes,
        "n_reference_pairs": len(pair_ids),
        "progress": _progress(session, survey_id),
        **_summary(frames, classes, geometry),
        "runs": {},
        "_frames": frames,
    }
    checks = _pair_checks(session, pair_ids, auto, manual)
    out["confidence_curve"] = review_curve(checks)
    out["_checks"] = checks
    for name in compare:
        if len(pair_ids) > MAX_COMPARE_PAIRS:
            raise InputError(
                f"comparing presets re-runs the transfer; {len(pair_ids)} reference pairs is more "
                f"than {MAX_COMPARE_PAIRS}",
                field="compare",
            )
        rerun = _rerun(session, survey, pair_ids, name, store)
        run_frames = [(rerun[p], manual[p]) for p in pair_ids]
        out["runs"][name] = _summary(run_frames, classes, geometry)
        out["runs"][name]["_frames"] = run_frames
    return out


def _strip(d: dict[str, Any]) -> dict[str, Any]:
    d.pop("_frames", None)
    d.pop("_checks", None)
    for run in d.get("runs", {}).values():
        run.pop("_frames", None)
    return d


def _presets(compare: str | None) -> list[str]:
    names = [c.strip() for c in (compare or "").split(",") if c.strip()]
    for name in names:
        if name not in ("paper", "default"):
            raise InputError(f"unknown preset {name!r} in compare; use paper and/or default", field="compare")
    return names[:2]


@router.get("/api/surveys/{survey_id}/dashboard")
async def read_dashboard(
    survey_id: int,
    settings: SettingsDep,
    compare: str | None = Query(None, description="presets to re-run, e.g. paper,default"),
) -> dict[str, Any]:
    """Table I of the stored automatic boxes against the manual ones, with chart data."""
    names = _presets(compare)

    def work() -> dict[str, Any]:
        with Session(get_engine()) as session:
            return _strip(survey_dashboard(session, survey_id, names, ImageStore(settings.store_dir)))

    return await run_in_threadpool(work)


@router.get("/api/dashboard")
async def read_all_dashboards(
    session: SessionDep, settings: SettingsDep, compare: str | None = Query(None)
) -> dict[str, Any]:
    """Every survey's dashboard and the tables over all surveys together."""
    names = _presets(compare)
    ids = [sid for sid in session.exec(select(Survey.id).order_by(col(Survey.id))) if sid is not None]

    def work() -> dict[str, Any]:
        with Session(get_engine()) as s:
            per = [survey_dashboard(s, sid, names, ImageStore(settings.store_dir)) for sid in ids]
        classes = list(dict.fromkeys(c for d in per for c in d["classes"]))
        frames = [f for d in per for f in d["_frames"]]
        combined: dict[str, Any] = {"classes": classes, **_summary(frames, classes, None), "runs": {}}
        combined["iou_vs_range"] = [pt for d in per for pt in d["iou_vs_range"]]
        combined["progress"] = {
            k: sum(d["progress"][k] for d in per) for k in ("pairs", "reviewed", "skipped", "unreviewed")
        }
        combined["n_reference_pairs"] = sum(d["n_reference_pairs"] for d in per)
        combined["confidence_curve"] = review_curve([c for d in per for c in d["_checks"]])
        for name in names:
            run_frames = [f for d in per for f in d["runs"][name]["_frames"]]
            combined["runs"][name] = _summary(run_frames, classes, None)
        return {"all": combined, "surveys": [_strip(d) for d in per]}

    return await run_in_threadpool(work)
