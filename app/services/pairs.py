"""Pairs as the API shows them: filtered keyset pages, pair detail, review status, a saved box's answer."""

from __future__ import annotations

import base64
import binascii
import math
from dataclasses import dataclass
from typing import Any, Literal, cast

from sqlalchemy import and_, func, literal_column, or_, select, update
from sqlalchemy.orm import InstrumentedAttribute
from sqlmodel import Session, col

from app.core.errors import InputError
from app.core.geometry import fan_layout
from app.image_store import ImageStore
from app.models import (
    Box,
    BoxRevision,
    BoxSource,
    Modality,
    Pair,
    ReviewStatus,
    ReviewUpdate,
    Survey,
    TransferOutcome,
    User,
    label_of,
    utcnow,
)
from app.services.autolabel import retransfer_if_optical
from app.services.boxes import box_public, sonar_matches, user_names
from app.services.errors import ConflictError, NotFoundError, found
from app.services.surveys import survey_geometry, survey_key

MAX_LIMIT = 1000
# `n_manual > 0` as written in ix_pair_manual's predicate, the constant inline: SQLite uses a partial index
# only for a query term that matches its predicate, and neither engine proves it from a bound parameter.
HAS_MANUAL = col(Pair.n_manual) > literal_column("0")
COUNT_CAP = 10_000  # the list counts its matches up to this many, then answers "more than COUNT_CAP"


@dataclass(frozen=True)
class PairFilters:
    """The list filters of GET /api/surveys/{id}/pairs (and of jobs over a filtered set of pairs)."""

    status: ReviewStatus | None = None
    label: str | None = None
    has_auto: bool | None = None
    has_manual: bool | None = None
    iou_below: float | None = None
    disagree: bool | None = None
    t_from: float | None = None
    t_to: float | None = None

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> PairFilters:
        data = dict(data or {})
        if "cls" in data:  # the deprecated name, in requests and in jobs stored before `label`
            try:
                data["label"] = label_of(data.get("label"), data.pop("cls"))
            except ValueError as exc:
                raise InputError(f"filters: {exc}", field="filters") from None
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(data) - known)
        if unknown:
            raise InputError(
                f"unknown filter(s) {', '.join(unknown)}; use {', '.join(sorted(known))}", field="filters"
            )
        try:
            if data.get("status") is not None:
                data["status"] = ReviewStatus(data["status"])
            for name in ("iou_below", "t_from", "t_to"):
                if data.get(name) is not None:
                    data[name] = float(data[name])
        except ValueError as exc:
            raise InputError(f"bad filter value: {exc}", field="filters") from None
        return cls(**data)

    def conditions(self, survey_id: int, session: Session | None = None) -> list[Any]:
        """WHERE terms on the pair row alone, so ix_pair_filters answers them without the table."""
        where: list[Any] = [Pair.survey_id == survey_id]
        if self.status is not None:
            where.append(Pair.status == self.status)
        if self.label is not None:
            where.append(col(Pair.sonar_classes).contains(f",{self.label},", autoescape=True))
        if self.has_auto is not None:
            where.append(Pair.n_auto > 0 if self.has_auto else Pair.n_auto == 0)
        if self.has_manual is not None:
            where.append(HAS_MANUAL if self.has_manual else Pair.n_manual == 0)
        if self.iou_below is not None:
            # A pair has a min_iou only with manual boxes: the term adds no condition but the index.
            where += [col(Pair.min_iou) < self.iou_below, HAS_MANUAL]
        if self.disagree is not None:
            # Disagreement: manual boxes exist and not every box on both sides matches at IOU >= 0.5.
            differs = or_(col(Pair.n_agree) < Pair.n_auto, col(Pair.n_agree) < Pair.n_manual)
            where += [HAS_MANUAL, differs] if self.disagree else [~and_(col(Pair.n_manual) > 0, differs)]
        if session is not None and (self.t_from is not None or self.t_to is not None):
            # Pairs are indexed in time order, so a time range is an index range: its ends are the first
            # entries of the timestamp index (survey_id, timestamp_s, index) at or after t_from and at or
            # before t_to. (A min()/max() of index over the range lets PostgreSQL walk the index of
            # `index` instead, reading up to every pair of the survey.)
            if self.t_from is not None:
                first = session.execute(
                    select(col(Pair.index))
                    .where(col(Pair.survey_id) == survey_id, col(Pair.timestamp_s) >= self.t_from)
                    .order_by(col(Pair.timestamp_s), col(Pair.index))
                    .limit(1)
                ).scalar()
                where.append(Pair.index >= (first if first is not None else 2**62))
            if self.t_to is not None:
                last = session.execute(
                    select(col(Pair.index))
                    .where(col(Pair.survey_id) == survey_id, col(Pair.timestamp_s) <= self.t_to)
                    .order_by(col(Pair.timestamp_s).desc(), col(Pair.index).desc())
                    .limit(1)
                ).scalar()
                where.append(Pair.index <= (last if last is not None else -1))
            return where
        if self.t_from is not None:
            where.append(Pair.timestamp_s >= self.t_from)
        if self.t_to is not None:
            where.append(Pair.timestamp_s <= self.t_to)
        return where


def get_pair(*, session: Session, pair_id: int) -> Pair:
    missing = f"pair {pair_id} not found; list pairs at GET /api/surveys/{{id}}/pairs"
    return found(session.get(Pair, pair_id), missing)


PairOrder = Literal["time", "confidence"]
PAIR_ORDERS: tuple[PairOrder, ...] = ("time", "confidence")


def encode_cursor(key: float | None, pair_id: int, count: int, order: PairOrder = "time") -> str:
    """The last row's sort key and id, and the filtered count of the first page, carried along the walk.

    The key is the pair's index in time order, its confidence (`c<float>`, `cn` for none) in
    confidence order.
    """
    if order == "time":
        text = f"{int(key)}:{pair_id}:{count}"  # type: ignore[arg-type]
    else:
        text = f"c{'n' if key is None else repr(float(key))}:{pair_id}:{count}"
    return base64.urlsafe_b64encode(text.encode()).decode().rstrip("=")


def decode_cursor(cursor: str, order: PairOrder = "time") -> tuple[float | None, int, int]:
    try:
        text = base64.urlsafe_b64decode(cursor + "=" * (-len(cursor) % 4)).decode()
        key_text, id_text, count_text = text.split(":")
        key: float | None
        if key_text.startswith("c") != (order == "confidence"):
            raise InputError(
                f"this cursor belongs to another order than order={order}; pass the order of the "
                "first page with its next_cursor",
                field="cursor",
            )
        if order == "time":
            key = int(key_text)
        else:
            key = None if key_text == "cn" else float(key_text[1:])
            if key is not None and not math.isfinite(key):
                raise ValueError(key_text)
        return key, int(id_text), int(count_text)
    except (ValueError, binascii.Error, UnicodeDecodeError):
        raise InputError(
            "bad cursor; pass the next_cursor of the previous page unchanged", field="cursor"
        ) from None


def filtered_pair_ids(*, session: Session, survey_id: int, filters: PairFilters) -> list[int]:
    """Every pair id matching the filters, in time order (for jobs over a filtered set)."""
    stmt = (
        select(col(Pair.id))
        .where(*filters.conditions(survey_id, session))
        .order_by(col(Pair.index), col(Pair.id))
    )
    return list(session.execute(stmt).scalars())


def _after(key_column: Any, key: float | None, pair_id: int) -> Any:
    """Keyset condition: rows after (key, id) in (key, id) order."""
    return or_(key_column > key, and_(key_column == key, col(Pair.id) > pair_id))


def _page_ids(
    *, session: Session, where: list[Any], order: PairOrder, after: tuple[float | None, int] | None, n: int
) -> list[int]:
    """The ids of the next `n` rows after `after`, from the order's covering index.

    Confidence order: pairs with a confidence, least first, then the pairs without one (no automatic
    box) by id; each part is one range of ix_pair_confidence, so no database sorts them differently.
    """
    pair_id = col(Pair.id)
    if order == "time":
        terms = [_after(col(Pair.index), *after)] if after else []
        stmt = select(pair_id).where(*where, *terms).order_by(col(Pair.index), pair_id).limit(n)
        return list(session.execute(stmt).scalars())
    confidence = col(Pair.confidence)
    ids: list[int] = []
    if after is None or after[0] is not None:
        terms = [confidence.is_not(None)] + ([_after(confidence, *after)] if after else [])
        stmt = select(pair_id).where(*where, *terms).order_by(confidence, pair_id).limit(n)
        ids = list(session.execute(stmt).scalars())
    if len(ids) < n:
        terms = [confidence.is_(None)] + ([pair_id > after[1]] if after and after[0] is None else [])
        stmt = select(pair_id).where(*where, *terms).order_by(confidence, pair_id).limit(n - len(ids))
        ids += session.execute(stmt).scalars()
    return ids


def list_pairs(
    *,
    session: Session,
    survey_id: int,
    filters: PairFilters,
    limit: int = 100,
    cursor: str | None = None,
    order: PairOrder = "time",
) -> tuple[list[dict[str, Any]], str | None, int]:
    """One keyset page on (index, id), or on (confidence, id) for `order="confidence"`: as fast
    at the last page of 100k pairs as at the first.

    The count is exact up to `COUNT_CAP`; COUNT_CAP + 1 means more than COUNT_CAP (see `count_shown`).

    The rows are PairSummary-shaped dicts, JSON-ready: the list is the busiest read of the API, so it
    builds no ORM or pydantic objects.
    """
    if session.execute(select(col(Survey.id)).where(col(Survey.id) == survey_id)).first() is None:
        raise NotFoundError(f"survey {survey_id} not found; list surveys at GET /api/surveys")
    if not 1 <= limit <= MAX_LIMIT:
        raise InputError(f"limit must be between 1 and {MAX_LIMIT}", field="limit")
    if order not in PAIR_ORDERS:
        raise InputError(f"unknown order {order!r}; use {' or '.join(PAIR_ORDERS)}", field="order")
    where = filters.conditions(survey_id, session)
    after: tuple[float | None, int] | None = None
    if cursor:
        # Later pages reuse the first page's count: counting costs a pass over the survey.
        after_key, after_id, total = decode_cursor(cursor, order)
        after = (after_key, after_id)
    else:
        # Counted up to one past the cap: the pairs a filter matches in a 1M-pair survey would take a
        # sequential scan, and past 10 000 the exact number tells a reviewer nothing.
        capped = select(col(Pair.id)).where(*where).limit(COUNT_CAP + 1).subquery()
        total = int(session.execute(select(func.count()).select_from(capped)).scalar() or 0)
    # Ids first (from the covering index), then the rows of this page only.
    page_ids = _page_ids(session=session, where=where, order=order, after=after, n=limit + 1)
    more = len(page_ids) > limit
    page_ids = page_ids[:limit]
    stmt = select(*SUMMARY_COLUMNS).where(col(Pair.id).in_(page_ids))
    rows = session.execute(stmt).all() if page_ids else []
    position = {pid: k for k, pid in enumerate(page_ids)}
    rows = sorted(rows, key=lambda r: position[r[0]])  # the page's order
    summaries = summarise(session=session, survey_id=survey_id, rows=list(rows))
    last = summaries[-1] if summaries else None
    next_cursor = None
    if more and last:
        key = last["index"] if order == "time" else last["confidence"]
        next_cursor = encode_cursor(key, last["id"], total, order)
    return summaries, next_cursor, total


def count_shown(total: int) -> tuple[int, bool]:
    """The count a client sees and whether it is capped (then the filter matches more than it)."""
    return min(total, COUNT_CAP), total > COUNT_CAP


# The class attributes are InstrumentedAttributes at run time; the models annotate the row values.
SUMMARY_COLUMNS = cast(
    "tuple[InstrumentedAttribute[Any], ...]",
    (Pair.id, Pair.index, Pair.sonar_frame_id, Pair.optical_frame_id, Pair.timestamp_s,
     Pair.gap_s, Pair.status, Pair.n_auto, Pair.n_manual, Pair.min_iou, Pair.confidence,
     Pair.sonar_classes),
)


NEIGHBOUR_SPAN = 4  # a page's neighbours are one index range while it spans at most 4 pairs per row
MAX_NEIGHBOUR_PROBES = 400  # past this many rows, one range (SQLite binds at most 999 parameters)


def summarise(*, session: Session, survey_id: int, rows: list[Any]) -> list[dict[str, Any]]:
    """PairSummary dicts of `SUMMARY_COLUMNS` rows, with each pair's neighbours in time order."""
    if not rows:
        return []
    lo, hi = min(r[1] for r in rows) - 1, max(r[1] for r in rows) + 1
    if hi - lo <= NEIGHBOUR_SPAN * len(rows) or len(rows) > MAX_NEIGHBOUR_PROBES:
        near = col(Pair.index).between(lo, hi)
    else:
        # A page of a rare filter spreads over the survey (100 reviewed pairs in 50 000): read the
        # neighbours by index, not every pair in between.
        near = col(Pair.index).in_(sorted({r[1] + step for r in rows for step in (-1, 1)}))
    by_index = dict(
        session.execute(
            select(col(Pair.index), col(Pair.id)).where(col(Pair.survey_id) == survey_id, near)
        ).all()
    )
    return [
        {"id": pid, "index": index, "sonar_frame_id": sonar_id, "optical_frame_id": optical_id,
         "timestamp_s": t_s, "gap_s": gap_s, "status": status.value, "n_auto": n_auto, "n_manual": n_manual,
         "min_iou": min_iou, "confidence": confidence,
         "classes": [c for c in classes.split(",") if c],
         "prev_id": by_index.get(index - 1), "next_id": by_index.get(index + 1)}
        for (pid, index, sonar_id, optical_id, t_s, gap_s, status, n_auto, n_manual, min_iou, confidence,
             classes) in rows
    ]


_GRID_JSON_CACHE: dict[tuple[int, Any], tuple[dict[str, Any], dict[str, Any]]] = {}


def _sonar_grid_json(survey: Survey) -> tuple[dict[str, Any], dict[str, Any]]:
    """The survey's sonar grid and fan layout as JSON-ready dicts (a survey's geometry never changes).

    Keyed like the survey's geometry, so a new survey that reuses a deleted one's id is not served
    stale. Callers must not modify the dicts.
    """
    key = survey_key(survey)
    cached = _GRID_JSON_CACHE.get(key)
    if cached is None:
        geometry = survey_geometry(survey)
        layout = fan_layout(geometry)
        cached = (
            {
                "range_min_m": geometry.range_min_m,
                "range_max_m": geometry.range_max_m,
                "bearings_deg": [float(b) for b in geometry.bearings_deg],
                "yaw_offset_deg": geometry.yaw_offset_deg,
            },
            {
                "px_per_m": layout.px_per_m,
                "width_px": layout.width_px,
                "height_px": layout.height_px,
                "x_left_m": layout.x_left_m,
                "y_top_m": layout.y_top_m,
            },
        )
        _GRID_JSON_CACHE[key] = cached
    return cached


def pair_detail(*, session: Session, pair_id: int) -> dict[str, Any]:
    """Everything the review page needs for one pair, in one answer."""
    pair = get_pair(session=session, pair_id=pair_id)
    survey = session.get(Survey, pair.survey_id)
    assert survey is not None and pair.id is not None
    row = tuple(getattr(pair, column.key) for column in SUMMARY_COLUMNS)
    summary = summarise(session=session, survey_id=survey.id, rows=[row])[0]  # type: ignore[arg-type]
    boxes = (
        session.execute(select(Box).where(col(Box.pair_id) == pair_id).order_by(col(Box.id))).scalars().all()
    )
    names = user_names(session, boxes)
    auto = [b for b in boxes if b.modality == Modality.sonar and b.source == BoxSource.auto]
    manual = [b for b in boxes if b.modality == Modality.sonar and b.source == BoxSource.manual]
    matches = [
        {
            "auto_id": auto[m.auto_index].id if m.auto_index is not None else None,
            "manual_id": manual[m.ref_index].id if m.ref_index is not None else None,
            "iou": round(m.iou, 4),
            "cls": m.label,
            "label": m.label,
        }
        for m in sonar_matches(auto, manual)
    ]
    outcomes = (
        session.execute(
            select(TransferOutcome)
            .where(col(TransferOutcome.pair_id) == pair_id)
            .order_by(col(TransferOutcome.id))
        )
        .scalars()
        .all()
    )
    geometry_json, fan_json = _sonar_grid_json(survey)
    reviewer = session.get(User, pair.reviewer_id) if pair.reviewer_id is not None else None
    base = f"/api/pairs/{pair_id}"
    return summary | {
        "survey_id": survey.id,
        "sonar": {
            "width": survey.sonar_width,
            "height": survey.sonar_height,
            "url_polar": f"{base}/image/sonar?view=polar",
            "url_fan": f"{base}/image/sonar?view=fan",
            "url_stage": f"{base}/image/stage/{{stage}}",
            "geometry": geometry_json,
            "fan": fan_json,
        },
        "optical": {
            "width": survey.optical_width,
            "height": survey.optical_height,
            "url_raw": f"{base}/image/optical?undistort=0",
            "url_undistorted": f"{base}/image/optical?undistort=1",
        },
        "camera": survey.camera,
        "boxes": [box_public(b, names).model_dump(mode="json") for b in boxes],
        "matches": matches,
        "misses": [
            {"optical_box_id": o.optical_box_id, "reason": o.reason, "cls": o.label, "label": o.label}
            for o in outcomes
            if o.reason is not None
        ],
        "azimuth_bands": [
            {
                "optical_box_id": o.optical_box_id,
                "class": o.label,
                "label": o.label,
                "col0": o.col0,
                "col1": o.col1,
                "bearing_deg0": o.bearing_deg0,
                "bearing_deg1": o.bearing_deg1,
                "sonar_box_id": o.sonar_box_id,
            }
            for o in outcomes
        ],
        "review": {
            "status": pair.status,
            "reviewer": reviewer.name if reviewer else None,
            "reviewed_at": pair.reviewed_at,
            "version": pair.version,
            "no_object": pair.no_object,
        },
    }


def box_answer(
    *, session: Session, store: ImageStore, box: Box, names: dict[int, str]
) -> dict[str, Any]:
    """The answer to a saved box: the box, and for an optical box the re-run transfer's PairDetail
    under `retransfer` (what the review page redraws)."""
    out = box_public(box, names).model_dump(mode="json")
    detail = retransfer_if_optical(session=session, store=store, box=box)
    if detail is not None:
        out["retransfer"] = detail
    return out


def set_review(*, session: Session, pair_id: int, data: ReviewUpdate, user_id: int | None) -> Pair:
    """Set the review status if `data.version` is current (compare-and-set; stale -> ConflictError)."""
    pair = get_pair(session=session, pair_id=pair_id)
    before = {"status": pair.status.value, "no_object": pair.no_object, "version": pair.version}
    result = session.execute(
        update(Pair)
        .where(col(Pair.id) == pair_id, col(Pair.version) == data.version)
        .values(
            status=data.status,
            no_object=data.no_object,
            reviewer_id=user_id,
            reviewed_at=None if data.status == ReviewStatus.unreviewed else utcnow(),
            version=Pair.version + 1,
        )
    )
    if result.rowcount != 1:  # type: ignore[attr-defined]
        session.rollback()
        session.refresh(pair)
        current = {
            "status": pair.status,
            "no_object": pair.no_object,
            "version": pair.version,
            "reviewed_at": pair.reviewed_at.isoformat() if pair.reviewed_at else None,
        }
        raise ConflictError(
            f"pair {pair_id}'s review was changed by someone else (your version {data.version}, "
            f"current {pair.version}); reload the pair",
            current,
        )
    # The audit trail: review changes sit beside the box revisions of the pair.
    after = {"status": data.status.value, "no_object": data.no_object, "version": data.version + 1}
    session.add(BoxRevision(box_id=None, pair_id=pair_id, action="review", user_id=user_id, before=before,
                            after=after))
    session.commit()
    session.refresh(pair)
    return pair
