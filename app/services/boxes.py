"""Every write of a box row: the row builder, the insert, the delete and the replace (each with its
audit revision and the pair statistics), edits with versions, accept and restore; the box as the API
shows it, which is also the one shape of a revision's box.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from datetime import datetime
from typing import Any, cast

from sqlalchemy import bindparam, delete, insert, inspect, select, update
from sqlalchemy.orm import InstrumentedAttribute, load_only
from sqlmodel import Session, col

from app.core import boxes as core_boxes
from app.core.errors import InputError
from app.core.geometry import SonarGeometry
from app.core.metrics import Match, match_boxes
from app.models import (
    Box,
    BoxCreate,
    BoxPublic,
    BoxRevision,
    BoxSource,
    BoxUpdate,
    Modality,
    Pair,
    Survey,
    User,
    utcnow,
)
from app.services.errors import ConflictError, found
from app.services.surveys import survey_classes, survey_geometry

AGREE_IOU = 0.5
EXTENT_COLUMNS = ("range_m_lo", "range_m_hi", "bearing_deg_lo", "bearing_deg_hi")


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
        label=box.label,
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
        parent_box_id=box.parent_box_id,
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
    """A box as JSON for the audit trail and 409 answers: the one shape of every revision's box."""
    return box_public(box).model_dump(mode="json")


def box_row(
    *,
    pair_id: int,
    survey_id: int,
    modality: Modality,
    source: BoxSource,
    box: core_boxes.Box,
    geometry: SonarGeometry | None = None,
    user_id: int | None = None,
    job_id: int | None = None,
    param_set_id: int | None = None,
    optical_box_id: int | None = None,
    parent_box_id: int | None = None,
    confidence: float | None = None,
    box_id: int | None = None,
    version: int = 1,
    now: datetime | None = None,
) -> dict[str, Any]:
    """Every column of a new box row, for `insert_boxes`: the same keys each time, so rows batch.

    A sonar box takes its range and bearing extents from `geometry` (required for one).
    `box_id` is given only to bring a deleted box back under its old id.
    """
    if modality == Modality.sonar and geometry is None:
        raise ValueError("a sonar box row needs the survey's geometry for its extents")
    stamp = now or utcnow()
    row: dict[str, Any] = {
        "pair_id": pair_id,
        "survey_id": survey_id,
        "modality": modality,
        "source": source,
        "label": box.label,
        "x0": float(box.x0),
        "y0": float(box.y0),
        "x1": float(box.x1),
        "y1": float(box.y1),
        "score": None if box.score is None else float(box.score),
        "confidence": None if confidence is None else float(confidence),
        "job_id": job_id,
        "user_id": user_id,
        "param_set_id": param_set_id,
        "optical_box_id": optical_box_id,
        "parent_box_id": parent_box_id,
        "version": version,
        "created_at": stamp,
        "updated_at": stamp,
        **(
            sonar_extents(box.xyxy, geometry)
            if geometry is not None and modality == Modality.sonar
            else dict.fromkeys(EXTENT_COLUMNS)
        ),
    }
    if box_id is not None:
        row["id"] = box_id
    return row


def _refresh_stats(session: Session, written: Iterable[tuple[int, Modality, BoxSource]]) -> None:
    """Refresh the statistics of the pairs of the written (pair id, modality, source) boxes that
    count in them: automatic and manual sonar boxes."""
    ids = sorted({
        pair_id
        for pair_id, modality, source in written
        if modality == Modality.sonar and source in (BoxSource.auto, BoxSource.manual)
    })
    if len(ids) == 1:  # a reviewer's save: the precompiled single-pair statements
        refresh_pair_stats(session=session, pair_id=ids[0])
        return
    for start in range(0, len(ids), 900):  # SQLite's bound-parameter limit
        refresh_pairs_stats(session=session, pair_ids=ids[start : start + 900])


def _written_rows(rows: Iterable[Mapping[str, Any]]) -> list[tuple[int, Modality, BoxSource]]:
    return [(row["pair_id"], row["modality"], row["source"]) for row in rows]


def _written_boxes(boxes: Iterable[Box]) -> list[tuple[int, Modality, BoxSource]]:
    return [(box.pair_id, box.modality, box.source) for box in boxes]


def _record(
    session: Session,
    *,
    box_id: int | None,
    pair_id: int,
    action: str,
    user_id: int | None,
    before: dict[str, Any] | None,
    after: dict[str, Any] | None,
) -> None:
    session.add(
        BoxRevision(
            box_id=box_id, pair_id=pair_id, action=action, user_id=user_id, before=before, after=after
        )
    )


def _insert(
    session: Session, rows: Sequence[Mapping[str, Any]], action: str | None, user_id: int | None
) -> list[int]:
    if not rows:
        return []
    statement = insert(Box).returning(col(Box.id), sort_by_parameter_order=True)
    ids = list(session.execute(statement, list(rows)).scalars())
    if action is not None:
        for box_id, row in zip(ids, rows, strict=True):
            after = snapshot(Box(**{**row, "id": box_id}))
            _record(session, box_id=box_id, pair_id=row["pair_id"], action=action, user_id=user_id,
                    before=None, after=after)
    return ids


_BOX_COLUMNS = tuple(getattr(Box, c.key) for c in Box.__table__.columns)  # type: ignore[attr-defined]


def _delete(session: Session, where: Sequence[Any], action: str | None, user_id: int | None) -> list[Box]:
    removed = [
        Box(**row._asdict()) for row in session.execute(delete(Box).where(*where).returning(*_BOX_COLUMNS))
    ]
    if action is not None:
        for box in removed:
            _record(session, box_id=box.id, pair_id=box.pair_id, action=action, user_id=user_id,
                    before=snapshot(box), after=None)
    return removed


def insert_boxes(
    *,
    session: Session,
    rows: Sequence[Mapping[str, Any]],
    action: str | None = None,
    user_id: int | None = None,
) -> list[int]:
    """Insert rows made by `box_row` in one batch and return their ids, in order.

    With an `action` ("create", "import", "accept", "restore") each box gets its audit revision, the
    new box as `after`. The statistics of the pairs the boxes count in are refreshed in the same
    transaction; the caller commits.
    """
    ids = _insert(session, rows, action, user_id)
    _refresh_stats(session, _written_rows(rows))
    return ids


def delete_boxes(
    *, session: Session, where: Sequence[Any], action: str | None = None, user_id: int | None = None
) -> list[Box]:
    """Delete the boxes matching `where` in one statement and return them as they were (detached).

    With an `action` ("delete") each box gets its audit revision, the removed box as `before`. The
    pair statistics follow as with `insert_boxes`.
    """
    removed = _delete(session, where, action, user_id)
    _refresh_stats(session, _written_boxes(removed))
    return removed


def replace_boxes(
    *,
    session: Session,
    pair_ids: Sequence[int],
    source: BoxSource,
    rows: Sequence[Mapping[str, Any]],
    modality: Modality | None = None,
    action: str | None = None,
    user_id: int | None = None,
) -> list[int]:
    """Put the boxes of `rows` in place of the pairs' boxes of `source` (and `modality`); returns the
    new ids, in order.

    The new boxes go in first, so none takes the id of a box it replaces (a page or a revision may
    still name that one). With an `action`, the new boxes get `action` revisions and the old ones
    "delete" revisions. The pair statistics are refreshed once, for both.
    """
    by_pair = box_ids_by_pair(session=session, pair_ids=pair_ids, source=source, modality=modality)
    old_ids = [box_id for ids in by_pair.values() for box_id in ids]
    ids = _insert(session, rows, action, user_id)
    removed: list[Box] = []
    for start in range(0, len(old_ids), 900):  # SQLite's bound-parameter limit
        where = [col(Box.id).in_(old_ids[start : start + 900])]
        removed += _delete(session, where, "delete" if action is not None else None, user_id)
    _refresh_stats(session, _written_rows(rows) + _written_boxes(removed))
    return ids


def box_ids_by_pair(
    *, session: Session, pair_ids: Sequence[int], source: BoxSource, modality: Modality | None = None
) -> dict[int, list[int]]:
    """The ids of the pairs' boxes of `source` (and `modality`), by pair; pairs without any are left out."""
    out: dict[int, list[int]] = {}
    ids = sorted(set(pair_ids))
    for start in range(0, len(ids), 900):  # SQLite's bound-parameter limit
        where = [col(Box.pair_id).in_(ids[start : start + 900]), col(Box.source) == source]
        if modality is not None:
            where.append(col(Box.modality) == modality)
        for pair_id, box_id in session.execute(
            select(col(Box.pair_id), col(Box.id)).where(*where).order_by(col(Box.id))
        ):
            out.setdefault(pair_id, []).append(box_id)
    return out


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


def _survey_sizes(session: Session, survey_id: int) -> Survey:
    """The survey with its image sizes (what a save checks) and its cache key; the sonar grid loads
    on first use."""
    survey = session.get(
        Survey,
        survey_id,
        options=[
            load_only(
                *cast(
                    "tuple[InstrumentedAttribute[Any], ...]",
                    (Survey.created_at, Survey.sonar_width, Survey.sonar_height, Survey.optical_width,
                     Survey.optical_height),
                )
            )
        ],
    )
    return found(survey, f"survey {survey_id} not found")


def _checked_coords(
    values: dict[str, Any], *, modality: Modality, survey: Survey, classes: list[str]
) -> dict[str, Any]:
    if values["label"] not in classes:
        raise InputError(
            f"unknown class {values['label']!r}; this survey has {', '.join(classes)}", field="cls"
        )
    width, height = (
        (survey.sonar_width, survey.sonar_height)
        if modality == Modality.sonar
        else (survey.optical_width, survey.optical_height)
    )
    for name in ("x0", "y0", "x1", "y1"):
        if not math.isfinite(values[name]):
            raise InputError(f"{name} must be a finite number", field=name)
    candidate = core_boxes.Box(values["x0"], values["y0"], values["x1"], values["y1"], values["label"])
    core_boxes.validate_box(candidate, width, height, where=f"{modality.value} box")
    # Keep the part inside the image; a box hanging over the edge is a drawing slip.
    values["x0"], values["x1"] = max(0.0, values["x0"]), min(float(width), values["x1"])
    values["y0"], values["y1"] = max(0.0, values["y0"]), min(float(height), values["y1"])
    return values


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
    missing = f"box {box_id} not found; it may have been deleted (reload the pair)"
    return found(session.get(Box, box_id), missing)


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
        {"label": data.cls} | data.model_dump(include={"x0", "y0", "x1", "y1"}),
        modality=data.modality,
        survey=survey,
        classes=survey_classes(session=session, survey_id=survey.id),
    )
    row = box_row(
        pair_id=pair.id,
        survey_id=survey.id,
        modality=data.modality,
        source=data.source,
        box=core_boxes.Box(
            values["x0"], values["y0"], values["x1"], values["y1"], values["label"], data.score
        ),
        geometry=_geometry_for(survey, data.modality),
        user_id=user_id,
    )
    [box_id] = insert_boxes(session=session, rows=[row], action="create", user_id=user_id)
    return commit_keeping(session, get_box(session=session, box_id=box_id))


def create_sonar_boxes(
    *, session: Session, items: Sequence[tuple[int, BoxCreate]], user_id: int | None
) -> list[Box]:
    """Add manual sonar boxes to several pairs of one survey in one transaction (accepting proposals
    over the next pairs): every box is checked first, so a bad one writes none."""
    if not items:
        return []
    pair_ids = sorted({pair_id for pair_id, _ in items})
    pairs = {
        p.id: p for p in session.execute(select(Pair).where(col(Pair.id).in_(pair_ids))).scalars()
    }
    rows = []
    survey: Survey | None = None
    classes: list[str] = []
    for position, (pair_id, data) in enumerate(items):
        where = f"boxes[{position}]"
        pair = pairs.get(pair_id)
        if pair is None:
            raise InputError(f"{where}: pair {pair_id} not found", field="pair_id")
        if survey is None:
            survey = _survey_sizes(session, pair.survey_id)
            assert survey.id is not None, "a stored survey has an id"
            classes = survey_classes(session=session, survey_id=survey.id)
        elif pair.survey_id != survey.id:
            raise InputError(f"{where}: pair {pair_id} is in another survey; send one survey at a time",
                             field="pair_id")
        if data.modality != Modality.sonar or data.source != BoxSource.manual:
            raise InputError(
                f"{where}: only manual sonar boxes are written together; draw an optical box on its pair",
                field="modality",
            )
        try:
            values = _checked_coords(
                {"label": data.cls} | data.model_dump(include={"x0", "y0", "x1", "y1"}),
                modality=Modality.sonar, survey=survey, classes=classes,
            )
        except InputError as exc:
            raise InputError(f"{where}: {exc}", field=exc.problems[0].field) from None
        assert survey.id is not None and pair.id is not None
        rows.append(box_row(
            pair_id=pair.id,
            survey_id=survey.id,
            modality=Modality.sonar,
            source=BoxSource.manual,
            box=core_boxes.Box(values["x0"], values["y0"], values["x1"], values["y1"], values["label"]),
            geometry=survey_geometry(survey),
            user_id=user_id,
        ))
    ids = insert_boxes(session=session, rows=rows, action="create", user_id=user_id)
    session.flush()
    boxes = list(session.execute(select(Box).where(col(Box.id).in_(ids)).order_by(col(Box.id))).scalars())
    for box in boxes:
        session.expunge(box)
    session.commit()
    return boxes


def _geometry_for(survey: Survey, modality: Modality) -> SonarGeometry | None:
    return survey_geometry(survey) if modality == Modality.sonar else None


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
    if "cls" in changes:  # the API's name for it
        changes["label"] = changes.pop("cls")
    merged = {"label": box.label, "x0": box.x0, "y0": box.y0, "x1": box.x1, "y1": box.y1} | changes
    values = _checked_coords(
        merged,
        modality=box.modality,
        survey=survey,
        classes=survey_classes(session=session, survey_id=survey.id),
    )
    if box.modality == Modality.sonar:
        values |= sonar_extents(
            (values["x0"], values["y0"], values["x1"], values["y1"]), survey_geometry(survey)
        )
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
        box_id=box.id,
        pair_id=box.pair_id,
        action=action,
        user_id=user_id,
        before=before,
        after=snapshot(box),
    )
    _refresh_stats(session, _written_boxes([box]))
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
    removed = delete_boxes(
        session=session,
        where=[col(Box.id) == box_id, col(Box.version) == version],
        action="delete",
        user_id=user_id,
    )
    if not removed:
        session.rollback()
        current = get_box(session=session, box_id=box_id)
        raise ConflictError(
            f"box {box_id} was changed by someone else meanwhile; reload it", snapshot(current)
        )
    session.commit()
    return removed[0]


def accept_box(*, session: Session, box_id: int, user_id: int | None) -> Box:
    """Copy an automatic (or predicted) sonar box into a manual one that names it as its parent;
    the automatic box stays."""
    source = get_box(session=session, box_id=box_id)
    if source.source == BoxSource.manual:
        raise InputError(f"box {box_id} is already manual", field="source")
    survey = _survey_sizes(session, source.survey_id)
    row = box_row(
        pair_id=source.pair_id,
        survey_id=source.survey_id,
        modality=source.modality,
        source=BoxSource.manual,
        box=core_boxes.Box(source.x0, source.y0, source.x1, source.y1, source.label),
        geometry=_geometry_for(survey, source.modality),
        user_id=user_id,
        parent_box_id=source.id,
    )
    [manual_id] = insert_boxes(session=session, rows=[row], action="accept", user_id=user_id)
    return commit_keeping(session, get_box(session=session, box_id=manual_id))


def restore_deleted_box(
    *, session: Session, box_id: int, pair_id: int, state: Mapping[str, Any], user_id: int | None
) -> Box:
    """Bring a deleted box back under its id, as `state` (a `snapshot`) shows it, one version on."""
    pair = found(session.get(Pair, pair_id), f"pair {pair_id} not found")
    survey = _survey_sizes(session, pair.survey_id)
    modality = Modality(state["modality"])
    parent_id = state.get("parent_box_id")
    if parent_id is not None and session.get(Box, parent_id) is None:
        parent_id = None  # the box it was accepted from is gone since
    row = box_row(
        pair_id=pair_id,
        survey_id=pair.survey_id,
        modality=modality,
        source=BoxSource(state["source"]),
        box=core_boxes.Box(
            state["x0"], state["y0"], state["x1"], state["y1"], state["cls"], state.get("score")
        ),
        geometry=_geometry_for(survey, modality),
        user_id=user_id,
        parent_box_id=parent_id,
        box_id=box_id,
        version=int(state.get("version", 1)) + 1,
    )
    insert_boxes(session=session, rows=[row], action="restore", user_id=user_id)
    return commit_keeping(session, get_box(session=session, box_id=box_id))
