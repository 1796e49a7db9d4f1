"""The IOU dashboard: the paper's Table I, the IOU histogram, IOU against range, review progress and the
confidence curve (share of bad automatic boxes met against share of pairs reviewed, least confident first).

Automatic boxes are measured against the manual sonar boxes of the reference pairs (reviewed
pairs, or pairs with manual boxes). Comparing presets re-runs the transfer with them on the
reference pairs (in memory, nothing stored), so two runs sit side by side.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, astuple, dataclass, field, replace
from typing import Any, NamedTuple

import numpy as np
from sqlalchemy import and_, func, select, union
from sqlmodel import Session, col

from app.core import boxes as core_boxes
from app.core.errors import InputError
from app.core.geometry import SonarGeometry, SonarSpec
from app.core.metrics import ALL, Columns, FrameBoxes, FrameMatching, match_frames, matching_table
from app.core.optics import CameraModel
from app.image_store import ImageStore
from app.models import Box, BoxSource, Modality, Pair, ReviewStatus, SonarFrame, Survey
from app.services.autolabel import (
    compute_transfer,
    optical_boxes_by_pair,
    optical_sources,
    read_grey,
    resolve_params,
)
from app.services.confidence import BAD_IOU, PairChecks, review_curve
from app.services.pairs import HAS_MANUAL
from app.services.surveys import get_survey, review_counts, survey_classes, survey_geometry

HIST_BINS = 10
MAX_COMPARE_PAIRS = 2000
PRESETS = ("paper", "default")


@dataclass(frozen=True)
class Histogram:
    edges: list[float]
    counts: dict[str, list[int]]  # per class and "all", one count per bin


@dataclass(frozen=True)
class RangePoints(Columns):
    """The matched reference boxes for IOU against range, one array entry per box."""

    label: np.ndarray
    iou: np.ndarray
    range_m: np.ndarray
    frame: np.ndarray

    @classmethod
    def empty(cls) -> RangePoints:
        return cls(np.zeros(0, str), np.zeros(0), np.zeros(0), np.zeros(0, np.int64))

    def as_json(self) -> list[dict[str, Any]]:
        labels = self.label.tolist()
        return [
            {"cls": label, "label": label, "iou": iou, "range_m": r_m, "frame": frame}
            for label, iou, r_m, frame in zip(
                labels,
                self.iou.round(4).tolist(),
                self.range_m.round(3).tolist(),
                self.frame.tolist(),
                strict=True,
            )
        ]


@dataclass(frozen=True)
class IouSummary:
    """Table I of a set of frame pairs, with the chart data."""

    table: dict[str, dict[str, float | int]]
    histogram: Histogram
    iou_vs_range: RangePoints
    n_false_positives: int

    def as_json(self) -> dict[str, Any]:
        """What asdict gives, built directly (asdict deep-copies every one of the range points)."""
        return {
            "table": {name: dict(row) for name, row in self.table.items()},
            "histogram": {
                "edges": list(self.histogram.edges),
                "counts": {name: list(c) for name, c in self.histogram.counts.items()},
            },
            "iou_vs_range": self.iou_vs_range.as_json(),
            "n_false_positives": self.n_false_positives,
        }


@dataclass(frozen=True)
class Run:
    """One set of automatic boxes against the manual ones (frame i: reference pair i): the summary."""

    auto: FrameBoxes
    manual: FrameBoxes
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
    checks: PairChecks  # the reference pairs as the confidence curve sees them
    runs: dict[str, Run] = field(default_factory=dict)  # per compared preset

    def as_json(self) -> dict[str, Any]:
        return {
            "survey_id": self.survey_id,
            "name": self.name,
            "classes": self.classes,
            "n_reference_pairs": self.n_reference_pairs,
            "progress": asdict(self.progress),
            **self.stored.summary.as_json(),
            "runs": {name: run.summary.as_json() for name, run in self.runs.items()},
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
            **self.summary.as_json(),
            "runs": {name: run.as_json() for name, run in self.runs.items()},
            "progress": asdict(self.progress),
            "n_reference_pairs": self.n_reference_pairs,
            "confidence_curve": review_curve(PairChecks.concat([d.checks for d in self.surveys])),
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
    pair_ids, confidences, manual, auto = _reference(session, survey_id)
    if compare and len(pair_ids) > MAX_COMPARE_PAIRS:
        raise InputError(
            f"comparing presets re-runs the transfer; {len(pair_ids)} reference pairs is more "
            f"than {MAX_COMPARE_PAIRS}",
            field="compare",
        )
    geometry = _geometry(survey)

    def run(automatic: FrameBoxes, matching: FrameMatching | None = None) -> Run:
        return Run(automatic, manual, summarise(automatic, manual, classes, geometry, matching))

    stored_matching = match_frames(auto, manual)  # the stored boxes' matching serves the curve too

    return SurveyDashboard(
        survey_id=survey_id,
        name=survey.name,
        classes=classes,
        n_reference_pairs=len(pair_ids),
        progress=_progress(session, survey_id),
        stored=run(auto, stored_matching),
        checks=_pair_checks(pair_ids, confidences, auto, stored_matching),
        runs={name: run(_rerun(session, survey, pair_ids, name, store)) for name in compare},
    )


def all_dashboards(*, session: Session, compare: Sequence[str], store: ImageStore) -> AllDashboards:
    ids = list(session.execute(select(col(Survey.id)).order_by(col(Survey.id))).scalars())
    per = [survey_dashboard(session=session, survey_id=sid, compare=compare, store=store) for sid in ids]
    classes = list(dict.fromkeys(c for d in per for c in d.classes))

    def together(runs: list[Run]) -> IouSummary:
        auto = FrameBoxes.concat([r.auto for r in runs])
        return summarise(auto, FrameBoxes.concat([r.manual for r in runs]), classes, None)

    summary = together([d.stored for d in per])
    return AllDashboards(
        classes=classes,
        n_reference_pairs=sum(d.n_reference_pairs for d in per),
        progress=sum((d.progress for d in per), Progress()),
        # Ranges need each survey's own sonar grid: the points of every survey together.
        summary=replace(
            summary, iou_vs_range=RangePoints.concat([d.stored.summary.iou_vs_range for d in per])
        ),
        runs={name: together([d.runs[name] for d in per]) for name in compare},
        surveys=per,
    )


def summarise(
    auto: FrameBoxes,
    manual: FrameBoxes,
    classes: list[str],
    geometry: SonarGeometry | None,
    matching: FrameMatching | None = None,
) -> IouSummary:
    """Table I of the frame pairs, the IOU histogram and (with a sonar grid) IOU against range;
    `matching` is `match_frames(auto, manual)` when the caller has it already."""
    matching = matching if matching is not None else match_frames(auto, manual)
    table = matching_table(matching, auto, manual, classes)
    labels = manual.label[matching.ref]
    bins = np.minimum((matching.iou * HIST_BINS).astype(np.int64), HIST_BINS - 1)
    edges = [i / HIST_BINS for i in range(HIST_BINS + 1)]
    counts = {name: [0] * HIST_BINS for name in [*classes, ALL]}
    counts[ALL] = np.bincount(bins, minlength=HIST_BINS).tolist()
    for name in classes:
        counts[name] = np.bincount(bins[labels == name], minlength=HIST_BINS).tolist()
    points = RangePoints.empty()
    if geometry is not None:
        ref = manual.xyxy[matching.ref]
        range_m = np.asarray(geometry.range_m_at((ref[:, 1] + ref[:, 3]) / 2), dtype=np.float64).reshape(-1)
        points = RangePoints(
            labels, np.asarray(matching.iou, np.float64), range_m, manual.frame[matching.ref]
        )
    return IouSummary(table, Histogram(edges, counts), points, int(matching.false_positives.size))


def _reference_select(survey_id: int) -> Any:
    """The reference pairs' (id, index, confidence): reviewed, or with manual sonar boxes (`n_manual`
    counts them). Two index ranges, ix_pair_status and ix_pair_manual, not a pass over the survey."""
    columns = (col(Pair.id), col(Pair.index), col(Pair.confidence))
    reviewed = select(*columns).where(
        col(Pair.survey_id) == survey_id, col(Pair.status) == ReviewStatus.reviewed
    )
    with_manual = select(*columns).where(col(Pair.survey_id) == survey_id, HAS_MANUAL)
    return union(reviewed, with_manual).subquery("reference")


class Reference(NamedTuple):
    """The reference pairs in time order (frame i: pair_ids[i]) with their confidences, and the
    manual and the automatic sonar boxes of each."""

    pair_ids: list[int]
    confidences: list[float | None]
    manual: FrameBoxes
    auto: FrameBoxes


def _reference(session: Session, survey_id: int) -> Reference:
    """The reference pairs and their sonar boxes in one query: the pairs from two index ranges, each
    pair's boxes joined from ix_box_pair_source_coords alone (no box rows, no ORM objects), read as
    plain columns and grouped by pair with numpy."""
    reference = _reference_select(survey_id)
    boxes = and_(
        col(Box.pair_id) == reference.c.id,
        col(Box.modality) == Modality.sonar,
        col(Box.source).in_([BoxSource.manual, BoxSource.auto]),
    )
    # A pair without boxes gives one row whose box columns are NULL: coalesced, so every column
    # converts to a typed array at once (box id -1 marks that row).
    query = select(
        reference.c.id,
        reference.c.index,
        reference.c.confidence,
        func.coalesce(col(Box.id), -1),
        func.coalesce(col(Box.source) == BoxSource.manual, False),
        *(func.coalesce(c, 0.0) for c in (col(Box.x0), col(Box.y0), col(Box.x1), col(Box.y1))),
        func.coalesce(col(Box.label), ""),
    ).select_from(reference.outerjoin(Box, boxes))
    rows = session.connection().execute(query).all()  # Core rows: no ORM result processing
    columns = list(zip(*rows, strict=True)) if rows else [()] * 10
    box_id = np.array(columns[3], dtype=np.int64)
    # Sorted here, not by the database: 40 000 rows overflow PostgreSQL's default sort memory.
    order = np.lexsort((box_id, np.array(columns[1], dtype=np.int64)))  # time, then box id
    row_pair = np.array(columns[0], dtype=np.int64)[order]
    box_id = box_id[order]
    first = np.ones(row_pair.size, bool)  # a pair's first row starts its frame
    first[1:] = row_pair[1:] != row_pair[:-1]
    frame = np.cumsum(first) - 1
    pair_ids = row_pair[first].tolist()
    confidences = [columns[2][i] for i in order[first].tolist()]
    has_box = box_id >= 0
    is_manual = np.array(columns[4], dtype=bool)[order]
    xyxy = np.column_stack([np.array(c, dtype=np.float64)[order] for c in columns[5:9]]).reshape(-1, 4)
    label = np.array(columns[9], dtype=str)[order]

    def side(mask: np.ndarray) -> FrameBoxes:
        keep = np.flatnonzero(mask & has_box)
        return FrameBoxes(frame[keep], xyxy[keep], label[keep], len(pair_ids))

    return Reference(pair_ids, confidences, side(is_manual), side(~is_manual))


def _pair_checks(
    pair_ids: Sequence[int], confidences: Sequence[float | None], auto: FrameBoxes, matching: FrameMatching
) -> PairChecks:
    """The reference pairs with their confidence and how many of their automatic boxes are bad
    (IOU below 0.5 against the manual boxes, or matching none), for the confidence curve."""
    n_auto = np.bincount(auto.frame, minlength=len(pair_ids))
    low = matching.auto[(matching.auto >= 0) & (matching.iou < BAD_IOU)]
    bad = np.concatenate([low, matching.false_positives]).astype(np.int64)
    n_bad = np.bincount(auto.frame[bad], minlength=len(pair_ids))
    return PairChecks.of(pair_ids, confidences, n_auto, n_bad)


def _geometry(survey: Survey) -> SonarGeometry | None:
    try:
        return SonarSpec.from_json(survey.sonar).geometry(survey.sonar_height or None)
    except InputError:
        return None


def _progress(session: Session, survey_id: int) -> Progress:
    pairs, reviewed, skipped = review_counts(session=session, survey_id=survey_id)
    return Progress(pairs=pairs, reviewed=reviewed, skipped=skipped, unreviewed=pairs - reviewed - skipped)


def _rerun(
    session: Session, survey: Survey, pair_ids: list[int], preset_name: str, store: ImageStore
) -> FrameBoxes:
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
    out: list[list[core_boxes.Box]] = []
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
        out.append(
            [core_boxes.Box(b["x0"], b["y0"], b["x1"], b["y1"], b["label"], b["score"]) for b in result.boxes]
        )
    return FrameBoxes.from_lists(out)
