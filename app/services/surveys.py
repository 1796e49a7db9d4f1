"""Surveys: lookup, classes, the sonar grid (cached), counts, the public view, listing and deletion."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import delete, exists, func, select
from sqlmodel import Session, col

from app.config import Settings
from app.core.geometry import SonarGeometry, SonarSpec
from app.image_store import ImageStore
from app.models import (
    Box,
    BoxSource,
    DetectionModel,
    LabelClass,
    Modality,
    OpticalFrame,
    Pair,
    ReviewStatus,
    SonarFrame,
    Survey,
    SurveyCounts,
    SurveyPublic,
    SurveysPublic,
)
from app.services.errors import found

_GEOMETRY_CACHE: dict[tuple[int, datetime], SonarGeometry] = {}


def survey_key(survey: Survey) -> tuple[int, datetime]:
    """What identifies a survey in a cache: SQLite hands a deleted survey's id to the next one, so the
    id alone could serve the new survey what belonged to the old; the creation time tells them apart."""
    assert survey.id is not None, "a stored survey has an id"
    return survey.id, survey.created_at


def survey_geometry(survey: Survey) -> SonarGeometry:
    """The survey's sonar grid (cached per survey; a survey's geometry never changes)."""
    key = survey_key(survey)
    cached = _GEOMETRY_CACHE.get(key)
    if cached is None or cached.n_ranges != survey.sonar_height:
        cached = SonarSpec.from_json(survey.sonar).geometry(survey.sonar_height)
        _GEOMETRY_CACHE[key] = cached
    return cached


def get_survey(*, session: Session, survey_id: int) -> Survey:
    missing = f"survey {survey_id} not found; list surveys at GET /api/surveys"
    return found(session.get(Survey, survey_id), missing)


def survey_classes(*, session: Session, survey_id: int) -> list[str]:
    """The survey's class names in their fixed order (YOLO class ids are the positions)."""
    return list(
        session.execute(
            select(col(LabelClass.name))
            .where(col(LabelClass.survey_id) == survey_id)
            .order_by(col(LabelClass.position))
        ).scalars()
    )


def _count_of_numbered(session: Session, position: Any, survey_column: Any, survey_id: int) -> int:
    """Rows numbered 0..n-1 within a survey (ingest numbers them, and nothing deletes one): n is
    the last number + 1, one entry of the (survey, number) index instead of a pass over n rows."""
    last = session.execute(select(func.max(position)).where(survey_column == survey_id)).scalar()
    return 0 if last is None else int(last) + 1


def review_counts(*, session: Session, survey_id: int) -> tuple[int, int, int]:
    """(pairs, reviewed, skipped) from index entries only: the reviewed and the skipped pairs are
    two ranges of ix_pair_status. Counting every pair per status took 0.15-0.4 s at 1M pairs."""
    pairs = _count_of_numbered(session, col(Pair.index), col(Pair.survey_id), survey_id)
    rows = session.execute(
        select(col(Pair.status), func.count())
        .where(
            col(Pair.survey_id) == survey_id,
            col(Pair.status).in_([ReviewStatus.reviewed, ReviewStatus.skipped]),
        )
        .group_by(col(Pair.status))
    ).all()
    counts = {str(getattr(s, "value", s)): int(n) for s, n in rows}
    return pairs, counts.get("reviewed", 0), counts.get("skipped", 0)


def survey_counts(*, session: Session, survey: Survey) -> SurveyCounts:
    sid = survey.id
    assert sid is not None, "a stored survey has an id"
    pairs, reviewed, skipped = review_counts(session=session, survey_id=sid)
    box_counts = {
        (m, s): n
        for m, s, n in session.execute(
            select(col(Box.modality), col(Box.source), func.count())
            .where(col(Box.survey_id) == sid)
            .group_by(Box.modality, Box.source)
        ).all()
    }
    return SurveyCounts(
        pairs=pairs,
        optical_frames=_count_of_numbered(
            session, col(OpticalFrame.position), col(OpticalFrame.survey_id), sid
        ),
        sonar_frames=_count_of_numbered(session, col(SonarFrame.position), col(SonarFrame.survey_id), sid),
        unpaired_sonar=survey.n_unpaired_sonar,
        reviewed=reviewed,
        skipped=skipped,
        auto_boxes=box_counts.get((Modality.sonar, BoxSource.auto), 0),
        manual_boxes=box_counts.get((Modality.sonar, BoxSource.manual), 0),
        optical_boxes=sum(n for (m, _), n in box_counts.items() if m == Modality.optical),
    )


def survey_public(*, session: Session, survey: Survey) -> SurveyPublic:
    assert survey.id is not None, "a stored survey has an id"
    return SurveyPublic(
        id=survey.id,
        name=survey.name,
        created_at=survey.created_at,
        max_gap_s=survey.max_gap_s,
        classes=survey_classes(session=session, survey_id=survey.id),
        counts=survey_counts(session=session, survey=survey),
        mean_gap_s=survey.mean_gap_s,
        sonar=survey.sonar,
        camera=survey.camera,
        calibration=survey.calibration,
        sensor=survey.sensor,
    )


def surveys_public(*, session: Session) -> SurveysPublic:
    """Every survey, oldest first, with its classes and counts."""
    surveys = session.execute(select(Survey).order_by(col(Survey.id))).scalars().all()
    data = [survey_public(session=session, survey=s) for s in surveys]
    return SurveysPublic(data=data, count=len(data))


def delete_survey(*, session: Session, settings: Settings, survey_id: int) -> None:
    """Delete a survey with everything it owns; stored images no other survey uses are removed too."""
    survey = get_survey(session=session, survey_id=survey_id)
    files = set()
    for frame_table in (SonarFrame, OpticalFrame):
        files |= set(
            session.execute(
                select(col(frame_table.sha256), col(frame_table.ext)).where(
                    col(frame_table.survey_id) == survey_id
                )
            ).all()
        )
    model_paths = list(
        session.execute(
            select(col(DetectionModel.path)).where(col(DetectionModel.survey_id) == survey_id)
        ).scalars()
    )
    session.execute(delete(Survey).where(col(Survey.id) == survey.id))
    session.commit()
    store = ImageStore(settings.store_dir)
    for sha, ext in files:
        still_used = any(
            session.execute(select(exists().where(col(t.sha256) == sha))).scalar()
            for t in (SonarFrame, OpticalFrame)
        )
        if not still_used:
            store.remove(sha, ext)
    for path in model_paths:
        settings.models_dir.joinpath(path).unlink(missing_ok=True)
