"""The IOU dashboard: the paper's Table I, the IOU histogram, IOU against range, review progress and the
confidence curve (share of bad automatic boxes met against share of pairs reviewed, least confident first).

Automatic boxes are measured against the manual sonar boxes of the reference pairs (reviewed
pairs, or pairs with manual boxes). Comparing presets re-runs the transfer with them on the
reference pairs (in memory, nothing stored), so two runs sit side by side.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, astuple, dataclass, field, replace
from typing import Any

from sqlalchemy import func, or_, select
from sqlmodel import Session, col

from app.core import boxes as core_boxes
from app.core.errors import InputError
from app.core.geometry import SonarGeometry, SonarSpec
from app.core.metrics import ALL, iou_table, iou_values
from app.core.optics import CameraModel
from app.models import Box, BoxSource, Modality, Pair, ReviewStatus, SonarFrame, Survey
from app.services.autolabel import (
    compute_transfer,
    optical_boxes_by_pair,
    optical_sources,
    read_grey,
    resolve_params,
)
from app.services.boxes import to_core
from app.services.confidence import PairCheck, bad_boxes, review_curve
from app.services.surveys import get_survey, survey_classes, survey_geometry
from app.store import ImageStore

HIST_BINS = 10
MAX_COMPARE_PAIRS = 2000
PRESETS = ("paper", "default")

# Per reference pair: its automatic boxes and its manual ones.
FramePairs = list[tuple[list[core_boxes.Box], list[core_boxes.Box]]]


@dataclass(frozen=True)
class Histogram:
    edges: list[float]
    counts: dict[str, list[int]]  # per class and "all", one count per bin


@dataclass(frozen=True)
class RangePoint:
    cls: str
    iou: float
    range_m: float
    frame: int


@dataclass(frozen=True)
class IouSummary:
    """Table I of a set of frame pairs, with the chart data."""

    table: dict[str, dict[str, float | int]]
    histogram: Histogram
    iou_vs_range: list[RangePoint]
    n_false_positives: int


@dataclass(frozen=True)
class Run:
    """One set of automatic boxes against the manual ones: the frame pairs and their summary."""

    frames: FramePairs
    summary: IouSummary


@dataclass(frozen=True)
class Progress:
    pairs: int = 0
    reviewed: int = 0
    skipped: int = 0
    unreviewed: int = 0

    def __add__(self, other: Progress) -> Progress:
        return Progress(*(a + b for a, b in zip(astuple(self), astuple(other), strict=True)))


@dataclass(frozen=True)
class SurveyDashboard:
    survey_id: int
    name: str
    classes: list[str]
    n_reference_pairs: int
    progress: Progress
    stored: Run  # the stored automatic boxes
    checks: list[PairCheck]  # the reference pairs as the confidence curve sees them
    runs: dict[str, Run] = field(default_factory=dict)  # per compared preset

    def as_json(self) -> dict[str, Any]:
        return {
            "survey_id": self.survey_id,
            "name": self.name,
            "classes": self.classes,
            "n_reference_pairs": self.n_reference_pairs,
            "progress": asdict(self.progress),
            **asdict(self.stored.summary),
            "runs": {name: asdict(run.summary) for name, run in self.runs.items()},
            "confidence_curve": review_curve(self.checks),
        }


@dataclass(frozen=True)
class AllDashboards:
    """Every survey's dashboard, and the tables over all surveys together."""

    classes: list[str]
    n_reference_pairs: int
    progress: Progress
    summary: IouSummary
    runs: dict[str, IouSummary]
    surveys: list[SurveyDashboard]

    def as_json(self) -> dict[str, Any]:
        combined = {
            "classes": self.classes,
            **asdict(self.summary),
            "runs": {name: asdict(run) for name, run in self.runs.items()},
            "progress": asdict(self.progress),
            "n_reference_pairs": self.n_reference_pairs,
            "confidence_curve": review_curve([c for d in self.surveys for c in d.checks]),
        }
        return {"all": combined, "surveys": [d.as_json() for d in self.surveys]}


def compare_presets(compare: str | None) -> list[str]:
    """The presets named in `compare` ("paper,default"), two at most."""
    names = [c.strip() for c in (compare or "").split(",") if c.strip()]
    for name in names:
        if name not in PRESETS:
            raise InputError(f"unknown preset {name!r} in compare; use paper and/or default", field="compare")
    return names[:2]


def survey_dashboard(
    *, session: Session, survey_id: int, compare: Sequence[str], store: ImageStore
) -> SurveyDashboard:
    survey = get_survey(session=session, survey_id=survey_id)
    classes = survey_classes(session=session, survey_id=survey_id)
    pair_ids = _reference_pairs(session, survey_id)
    if compare and len(pair_ids) > MAX_COMPARE_PAIRS:
        raise InputError(
            f"comparing presets re-runs the transfer; {len(pair_ids)} reference pairs is more "
            f"than {MAX_COMPARE_PAIRS}",
            field="compare",
        )
    manual = _sonar_boxes(session, pair_ids, BoxSource.manual)
    auto = _sonar_boxes(session, pair_ids, BoxSource.auto)
    geometry = _geometry(survey)

    def run(automatic: dict[int, list[core_boxes.Box]]) -> Run:
        frames = [(automatic[p], manual[p]) for p in pair_ids]
        return Run(frames, summarise(frames, classes, geometry))

    return SurveyDashboard(
        survey_id=survey_id,
        name=survey.name,
        classes=classes,
        n_reference_pairs=len(pair_ids),
        progress=_progress(session, survey_id),
        stored=run(auto),
        checks=_pair_checks(session, pair_ids, auto, manual),
        runs={name: run(_rerun(session, survey, pair_ids, name, store)) for name in compare},
    )


def all_dashboards(*, session: Session, compare: Sequence[str], store: ImageStore) -> AllDashboards:
    ids = list(session.execute(select(col(Survey.id)).order_by(col(Survey.id))).scalars())
    per = [survey_dashboard(session=session, survey_id=sid, compare=compare, store=store) for sid in ids]
    classes = list(dict.fromkeys(c for d in per for c in d.classes))
    summary = summarise([f for d in per for f in d.stored.frames], classes, None)
    return AllDashboards(
        classes=classes,
        n_reference_pairs=sum(d.n_reference_pairs for d in per),
        progress=sum((d.progress for d in per), Progress()),
        # Ranges need each survey's own sonar grid: the points of every survey together.
        summary=replace(summary, iou_vs_range=[p for d in per for p in d.stored.summary.iou_vs_range]),
        runs={
            name: summarise([f for d in per for f in d.runs[name].frames], classes, None) for name in compare
        },
        surveys=per,
    )


def summarise(frames: FramePairs, classes: list[str], geometry: SonarGeometry | None) -> IouSummary:
    """Table I of the frame pairs, the IOU histogram and (with a sonar grid) IOU against range."""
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
            points.append(RangePoint(v.label, round(v.iou, 4), round(range_m, 3), v.frame))
    return IouSummary(table, Histogram(edges, counts), points, len(extras))


def _reference_pairs(session: Session, survey_id: int) -> list[int]:
    has_manual = select(col(Box.pair_id)).where(
        col(Box.survey_id) == survey_id,
        col(Box.modality) == Modality.sonar,
        col(Box.source) == BoxSource.manual,
    )
    query = (
        select(col(Pair.id))
        .where(
            col(Pair.survey_id) == survey_id,
            or_(col(Pair.status) == ReviewStatus.reviewed, col(Pair.id).in_(has_manual)),
        )
        .order_by(col(Pair.index))
    )
    return list(session.execute(query).scalars())


def _sonar_boxes(
    session: Session, pair_ids: Sequence[int], source: BoxSource
) -> dict[int, list[core_boxes.Box]]:
    out: dict[int, list[core_boxes.Box]] = {pid: [] for pid in pair_ids}
    for start in range(0, len(pair_ids), 500):
        chunk = list(pair_ids[start : start + 500])
        query = (
            select(Box)
            .where(
                col(Box.pair_id).in_(chunk), col(Box.modality) == Modality.sonar, col(Box.source) == source
            )
            .order_by(col(Box.pair_id), col(Box.id))
        )
        for box in session.execute(query).scalars():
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
        query = select(col(Pair.id), col(Pair.confidence)).where(col(Pair.id).in_(chunk))
        confidence.update({pid: value for pid, value in session.execute(query) if pid is not None})
    return [PairCheck(p, confidence.get(p), len(auto[p]), bad_boxes(auto[p], manual[p])) for p in pair_ids]


def _geometry(survey: Survey) -> SonarGeometry | None:
    try:
        return SonarSpec.from_json(survey.sonar).geometry(survey.sonar_height or None)
    except InputError:
        return None


def _progress(session: Session, survey_id: int) -> Progress:
    rows = session.execute(
        select(col(Pair.status), func.count())
        .where(col(Pair.survey_id) == survey_id)
        .group_by(col(Pair.status))
    ).all()
    counts = {str(getattr(s, "value", s)): int(n) for s, n in rows}
    return Progress(
        pairs=sum(counts.values()),
        reviewed=counts.get("reviewed", 0),
        skipped=counts.get("skipped", 0),
        unreviewed=counts.get("unreviewed", 0),
    )


def _rerun(
    session: Session, survey: Survey, pair_ids: list[int], preset_name: str, store: ImageStore
) -> dict[int, list[core_boxes.Box]]:
    """Automatic boxes of another preset for the reference pairs, computed in memory."""
    params = resolve_params(preset_name)
    geometry = survey_geometry(survey)
    camera = CameraModel.from_json(survey.camera)
    sources = optical_sources(session=session, survey_id=survey.id)  # type: ignore[arg-type]
    optical = optical_boxes_by_pair(session=session, pair_ids=pair_ids, sources=sources)
    frames = dict(
        session.execute(
            select(col(Pair.id), col(Pair.sonar_frame_id)).where(col(Pair.id).in_(pair_ids))
        ).all()
    )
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
            core_boxes.Box(b["x0"], b["y0"], b["x1"], b["y1"], b["label"], b["score"]) for b in result.boxes
        ]
    return out
