"""Boxes: create, update, delete and accept with versions and an audit trail; pair statistics."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, cast

from sqlalchemy import bindparam, delete, inspect, select, update
from sqlalchemy.orm import InstrumentedAttribute, load_only
from sqlmodel import Session, col

from app.core import boxes as core_boxes
from app.core.errors import InputError
from app.core.geometry import SonarGeometry, SonarSpec
from app.core.metrics import Match, match_boxes
from app.models import (
    Box,
    BoxCreate,
    BoxPublic,
    BoxRevision,
    BoxSource,
    BoxUpdate,
    LabelClass,
    Modality,
    Pair,
    Survey,
    User,
    utcnow,
)
from app.services.errors import ConflictError, NotFoundError

AGREE_IOU = 0.5
_GEOMETRY_CACHE: dict[int, SonarGeometry] = {}


def survey_geometry(survey: Survey) -> SonarGeometry:
    """The survey's sonar grid (cached per survey id; a survey's geometry never changes)."""
    assert survey.id is not None
    cached = _GEOMETRY_CACHE.get(survey.id)
    if cached is None or cached.n_ranges != survey.sonar_height:
        cached = SonarSpec.from_json(survey.sonar).geometry(survey.sonar_height)
        _GEOMETRY_CACHE[survey.id] = cached
    return cached


def sonar_extents(box: tuple[float, float, float, float], geometry: SonarGeometry) -> dict[str, float]:
    """Range (m) and bearing (deg) extents of a polar box."""
    x0, y0, x1, y1 = box
    return {
        "range_m_lo": float(geometry.range_m_at(y0)),
        "range_m_hi": float(geometry.range_m_at(y1)),
        "bearing_deg_lo": float(geometry.bearing_deg_at(x0)),
        "bearing_deg_hi": float(geometry.bearing_deg_at(x1)),
    }


def to_core(box: Box) -> core_boxes.Box:
    return core_boxes.Box(box.x0, box.y0, box.x1, box.y1, box.label, box.score)


def box_public(box: Box, user_names: dict[int, str] | None = None) -> BoxPublic:
    user = (user_names or {}).get(box.user_id) if box.user_id is not None else None
    has_range = box.range_m_lo is not None and box.range_m_hi is not None
    has_bearing = box.bearing_deg_lo is not None and box.bearing_deg_hi is not None
    assert box.id is not None, "a flushed box has an id"
    return BoxPublic(
        id=box.id,
        pair_id=box.pair_id,
        modality=box.modality,
        source=box.source,
        cls=box.label,
        x0=box.x0,
        y0=box.y0,
        x1=box.x1,
        y1=box.y1,
        score=box.score,
        confidence=box.confidence,
        job_id=box.job_id,
        user=user,
        version=box.version,
        created_at=box.created_at,
        updated_at=box.updated_at,
        range_m=[box.range_m_lo, box.range_m_hi] if has_range else None,  # type: ignore[list-item]
        bearing_deg=[box.bearing_deg_lo, box.bearing_deg_hi] if has_bearing else None,  # type: ignore[list-item]
        param_set_id=box.param_set_id,
        optical_box_id=box.optical_box_id,
    )


def user_names(session: Session, boxes: Sequence[Box]) -> dict[int, str]:
    ids = {b.user_id for b in boxes if b.user_id is not None}
    if not ids:
        return {}
    return {
        uid: name
        for uid, name in session.execute(select(col(User.id), col(User.name)).where(col(User.id).in_(ids)))
    }


def snapshot(box: Box) -> dict[str, Any]:
    """A box as JSON for the audit trail and 409 answers."""
    return box_public(box).model_dump(mode="json")


def sonar_matches(auto: Sequence[Box], manual: Sequence[Box]) -> list[Match]:
    return match_boxes([to_core(b) for b in auto], [to_core(b) for b in manual])


def pair_confidence(auto: Sequence[Any]) -> float | None:
    """A pair's confidence for the review order: the product of its automatic boxes' confidences, as if
    each were the chance its box is right, so a pair of several doubtful boxes comes before a pair of
    one (benchmarks/bench_confidence.py: it met more bad boxes early than the least box confidence or
    the mean). None without a box that has a confidence (boxes written before they were stored)."""
    known = [float(b.confidence) for b in auto if b.confidence is not None]
    return math.prod(known) if known else None


def pair_stats(auto: Sequence[Box], manual: Sequence[Box]) -> dict[str, Any]:
    """Counts, the worst IOU of a pair's automatic vs manual sonar boxes (None without manual boxes)
    and the pair's confidence from its automatic boxes."""
    matches = sonar_matches(auto, manual)
    n_agree = sum(
        1 for m in matches if m.auto_index is not None and m.ref_index is not None and m.iou >= AGREE_IOU
    )
    min_iou = min((m.iou for m in matches), default=None) if manual else None
    labels = sorted({b.label for b in auto} | {b.label for b in manual})
    return {"n_auto": len(auto), "n_manual": len(manual), "n_agree": n_agree, "min_iou": min_iou,
            "confidence": pair_confidence(auto), "sonar_classes": ",".join(["", *labels, ""])}


# The class attributes are InstrumentedAttributes at run time; the models annotate the row values.
_STATS_COLUMNS = cast(
    "tuple[InstrumentedAttribute[Any], ...]",
    (Box.pair_id, Box.source, Box.x0, Box.y0, Box.x1, Box.y1, Box.label, Box.score, Box.confidence),
)


def refresh_pair_stats(*, session: Session, pair_id: int) -> None:
    """Recompute the pair's filter columns from its sonar boxes (call inside the writing transaction).

    Every save runs this: plain Core statements on the session's connection, no ORM objects and no
    identity-map synchronisation (the pair's loaded object, if any, is expired by the commit).
    """
    session.flush()  # Core statements do not autoflush: pending box changes first
    connection = session.connection()
    rows = connection.execute(_PAIR_BOXES, {"pair_id": pair_id}).all()
    auto = [b for b in rows if b.source == BoxSource.auto]
    manual = [b for b in rows if b.source == BoxSource.manual]
    connection.execute(_PAIR_STATS.values(**pair_stats(auto, manual)), {"pair_id": pair_id})  # type: ignore[arg-type]


_BOX_TABLE, _PAIR_TABLE = Box.__table__, Pair.__table__  # type: ignore[attr-defined]
_PAIR_BOXES = (
    select(*(_BOX_TABLE.c[c.key] for c in _STATS_COLUMNS))
    .where(
        _BOX_TABLE.c.pair_id == bindparam("pair_id"),
        _BOX_TABLE.c.modality == Modality.sonar,
        _BOX_TABLE.c.source.in_([BoxSource.auto, BoxSource.manual]),
    )
    .order_by(_BOX_TABLE.c.id)
)
_PAIR_STATS = update(_PAIR_TABLE).where(_PAIR_TABLE.c.id == bindparam("pair_id"))


def refresh_pairs_stats(*, session: Session, pair_ids: Sequence[int]) -> None:
    """`refresh_pair_stats` for many pairs with one read and one batched update (a job chunk's write)."""
    if not pair_ids:
        return
    rows = session.execute(
        select(*_STATS_COLUMNS)
        .where(
            col(Box.pair_id).in_(pair_ids),
            col(Box.modality) == Modality.sonar,
            col(Box.source).in_([BoxSource.auto, BoxSource.manual]),
        )
        .order_by(col(Box.id))
    ).all()
    sides: dict[int, tuple[list[Any], list[Any]]] = {pid: ([], []) for pid in pair_ids}
    for row in rows:
        sides[row.pair_id][0 if row.source == BoxSource.auto else 1].append(row)
    session.execute(
        update(Pair),
        [{"id": pid, **pair_stats(auto, manual)} for pid, (auto, manual) in sides.items()],
    )


def _survey_classes(session: Session, survey_id: int) -> list[str]:
    return list(
        session.execute(
            select(col(LabelClass.name))
            .where(col(LabelClass.survey_id) == survey_id)
            .order_by(col(LabelClass.position))
        ).scalars()
    )


def _survey_sizes(session: Session, survey_id: int) -> Survey:
    """The survey with its image sizes only (what a save checks); the sonar grid loads on first use."""
    survey = session.get(
        Survey,
        survey_id,
        options=[
            load_only(
                *cast(
                    "tuple[InstrumentedAttribute[Any], ...]",
                    (Survey.sonar_width, Survey.sonar_height, Survey.optical_width, Survey.optical_height),
                )
            )
        ],
    )
    if survey is None:
        raise NotFoundError(f"survey {survey_id} not found")
    return survey


def _checked_coords(
    values: dict[str, Any], *, modality: Modality, survey: Survey, classes: list[str]
) -> dict[str, Any]:
    if values["cls"] not in classes:
        raise InputError(
            f"unknown class {values['cls']!r}; this survey has {', '.join(classes)}", field="cls"
        )
    width, height = (
        (survey.sonar_width, survey.sonar_height)
        if modality == Modality.sonar
        else (survey.optical_width, survey.optical_height)
    )
    for name in ("x0", "y0", "x1", "y1"):
        if not math.isfinite(values[name]):
            raise InputError(f"{name} must be a finite number", field=name)
    candidate = core_boxes.Box(values["x0"], values["y0"], values["x1"], values["y1"], values["cls"])
    core_boxes.validate_box(candidate, width, height, where=f"{modality.value} box")
    # Keep the part inside the image; a box hanging over the edge is a drawing slip.
    values["x0"], values["x1"] = max(0.0, values["x0"]), min(float(width), values["x1"])
    values["y0"], values["y1"] = max(0.0, values["y0"]), min(float(height), values["y1"])
    return values


def _record(
    session: Session,
    *,
    box: Box,
    pair_id: int,
    action: str,
    user_id: int | None,
    before: dict[str, Any] | None,
    after: dict[str, Any] | None,
) -> None:
    session.add(
        BoxRevision(
            box_id=box.id, pair_id=pair_id, action=action, user_id=user_id, before=before, after=after
        )
    )


def commit_keeping(session: Session, box: Box) -> Box:
    """Commit with `box` loaded and detached, so reading it afterwards runs no query.

    On a write session a query after the commit opens a new write transaction, which holds the
    write lock until the request ends and makes every other save wait for this answer.
    """
    session.flush()
    if inspect(box).expired_attributes:
        session.refresh(box)
    session.expunge(box)
    session.commit()
    return box


def get_box(*, session: Session, box_id: int) -> Box:
    box = session.get(Box, box_id)
    if box is None:
        raise NotFoundError(f"box {box_id} not found; it may have been deleted (reload the pair)")
    return box


def create_box(*, session: Session, pair: Pair, data: BoxCreate, user_id: int | None) -> Box:
    """Add a box drawn by a reviewer (source manual, or imported for optical corrections)."""
    survey = _survey_sizes(session, pair.survey_id)
    assert survey.id is not None and pair.id is not None, "stored rows have ids"
    if data.source not in (BoxSource.manual, BoxSource.imported):
        raise InputError(
            "only 'manual' (or 'imported' optical) boxes can be created here; automatic "
            "boxes come from jobs and retransfer",
            field="source",
        )
    values = _checked_coords(
        data.model_dump(include={"cls", "x0", "y0", "x1", "y1"}),
        modality=data.modality,
        survey=survey,
        classes=_survey_classes(session, survey.id),
    )
    extents: dict[str, Any] = (
        sonar_extents((values["x0"], values["y0"], values["x1"], values["y1"]), survey_geometry(survey))
        if data.modality == Modality.sonar
        else {}
    )
    values["label"] = values.pop("cls")
    box = Box(
        pair_id=pair.id,
        survey_id=survey.id,
        modality=data.modality,
        source=data.source,
        score=data.score,
        user_id=user_id,
        **values,
        **extents,
    )
    session.add(box)
    session.flush()
    _record(
        session,
        box=box,
        pair_id=pair.id,
        action="create",
        user_id=user_id,
        before=None,
        after=snapshot(box),
    )
    if box.modality == Modality.sonar:
        refresh_pair_stats(session=session, pair_id=pair.id)
    return commit_keeping(session, box)


def update_box(
    *, session: Session, box_id: int, data: BoxUpdate, user_id: int | None, action: str = "update"
) -> Box:
    """Change a box if `data.version` is current; a stale version raises ConflictError and writes nothing."""
    box = get_box(session=session, box_id=box_id)
    if box.source not in (BoxSource.manual, BoxSource.imported, BoxSource.optical_detection):
        raise InputError(
            f"a {box.source.value} box cannot be edited; accept it as manual first "
            f"(POST /api/boxes/{box_id}/accept)",
            field="source",
        )
    if data.version != box.version:
        raise ConflictError(
            f"box {box_id} was changed by someone else (your version {data.version}, "
            f"current {box.version}); reload it and apply your edit again",
            snapshot(box),
            data.model_dump(mode="json", exclude_unset=True),
        )
    survey = _survey_sizes(session, box.survey_id)
    assert survey.id is not None, "a stored survey has an id"
    changes = data.model_dump(exclude_unset=True, exclude={"version"})
    changes = {k: v for k, v in changes.items() if v is not None}
    merged = {"cls": box.label, "x0": box.x0, "y0": box.y0, "x1": box.x1, "y1": box.y1} | changes
    values = _checked_coords(
        merged, modality=box.modality, survey=survey, classes=_survey_classes(session, survey.id)
    )
    if box.modality == Modality.sonar:
        values |= sonar_extents(
            (values["x0"], values["y0"], values["x1"], values["y1"]), survey_geometry(survey)
        )
    values["label"] = values.pop("cls")
    before = snapshot(box)
    # Compare-and-set in SQL: two racing writers cannot both win.
    result = session.execute(
        update(Box)
        .where(col(Box.id) == box_id, col(Box.version) == data.version)
        .values(**values, version=Box.version + 1, updated_at=utcnow(), user_id=user_id),
        execution_options={"synchronize_session": False},  # the box is refreshed right after
    )
    if result.rowcount != 1:  # type: ignore[attr-defined]
        session.rollback()
        current = get_box(session=session, box_id=box_id)
        raise ConflictError(
            f"box {box_id} was changed by someone else meanwhile; reload it",
            snapshot(current),
            data.model_dump(mode="json", exclude_unset=True),
        )
    session.expire(box)
    session.refresh(box)
    _record(
        session,
        box=box,
        pair_id=box.pair_id,
        action=action,
        user_id=user_id,
        before=before,
        after=snapshot(box),
    )
    if box.modality == Modality.sonar:
        refresh_pair_stats(session=session, pair_id=box.pair_id)
    return commit_keeping(session, box)


def delete_box(*, session: Session, box_id: int, version: int, user_id: int | None) -> Box:
    """Delete a box at `version`; returns the deleted row's last state."""
    box = get_box(session=session, box_id=box_id)
    if version != box.version:
        raise ConflictError(
            f"box {box_id} was changed by someone else (your version {version}, current "
            f"{box.version}); reload it before deleting",
            snapshot(box),
            {"delete": True, "version": version},
        )
    before = snapshot(box)
    pair_id, modality = box.pair_id, box.modality
    result = session.execute(delete(Box).where(col(Box.id) == box_id, col(Box.version) == version))
    if result.rowcount != 1:  # type: ignore[attr-defined]
        session.rollback()
        current = get_box(session=session, box_id=box_id)
        raise ConflictError(
            f"box {box_id} was changed by someone else meanwhile; reload it", snapshot(current)
        )
    _record(session, box=box, pair_id=pair_id, action="delete", user_id=user_id, before=before, after=None)
    if modality == Modality.sonar:
        refresh_pair_stats(session=session, pair_id=pair_id)
    session.commit()
    return box


def accept_box(*, session: Session, box_id: int, user_id: int | None) -> Box:
    """Copy an automatic (or predicted) sonar box into a manual one; the automatic box stays."""
    source = get_box(session=session, box_id=box_id)
    if source.source == BoxSource.manual:
        raise InputError(f"box {box_id} is already manual", field="source")
    manual = Box(
        pair_id=source.pair_id,
        survey_id=source.survey_id,
        modality=source.modality,
        source=BoxSource.manual,
        label=source.label,
        x0=source.x0,
        y0=source.y0,
        x1=source.x1,
        y1=source.y1,
        score=None,
        user_id=user_id,
        range_m_lo=source.range_m_lo,
        range_m_hi=source.range_m_hi,
        bearing_deg_lo=source.bearing_deg_lo,
        bearing_deg_hi=source.bearing_deg_hi,
    )
    session.add(manual)
    session.flush()
    _record(
        session,
        box=manual,
        pair_id=source.pair_id,
        action="accept",
        user_id=user_id,
        before=snapshot(source),
        after=snapshot(manual),
    )
    if manual.modality == Modality.sonar:
        refresh_pair_stats(session=session, pair_id=source.pair_id)
    commit_keeping(session, manual)
    return manual
