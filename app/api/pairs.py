"""Pairs: filtered keyset pages, detail, review status, retransfer, and boxes drawn on a pair."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Query, Response, status
from pydantic import BaseModel, Field

from app.core.errors import InputError
from app.models import CLS_ALIAS, BoxCreate, PairsPublic, ReviewPublic, ReviewStatus, ReviewUpdate, label_of
from app.services.autolabel import retransfer_pair
from app.services.boxes import create_box
from app.services.pairs import (
    PairFilters,
    PairOrder,
    box_answer,
    count_shown,
    get_pair,
    list_pairs,
    pair_detail,
    set_review,
)
from app.services.propagate import MAX_PROPAGATE, propose_next
from app.web.deps import ActorNamesDep, ImageStoreDep, SessionDep, UserIdDep, WriteSessionDep
from app.web.responses import FastJSONResponse, run_read

router = APIRouter(tags=["pairs"])


class RetransferRequest(BaseModel):
    preset: str | None = Field(
        default=None, description="paper or default; omitted: the pair's last parameters"
    )
    params: dict[str, Any] = Field(default_factory=dict, description="parameter overrides")


@router.get("/api/surveys/{survey_id}/pairs", response_model=PairsPublic)
async def read_pairs(
    survey_id: int,
    session: SessionDep,
    status: ReviewStatus | None = None,
    label: str | None = Query(default=None, description="only pairs with a sonar box of this class"),
    cls: str | None = Query(default=None, description=CLS_ALIAS, deprecated=True),
    has_auto: bool | None = None,
    has_manual: bool | None = None,
    iou_below: float | None = Query(default=None, ge=0, le=1),
    disagree: bool | None = None,
    t_from: float | None = None,
    t_to: float | None = None,
    order: PairOrder = Query(
        default="time",
        description="time (index order) or confidence: the least confident pairs first (the product "
        "of their automatic boxes' confidences), pairs without automatic boxes last",
    ),
    limit: int = Query(default=100, ge=1, le=1000),
    cursor: str | None = None,
) -> Response:
    """One keyset page of the pairs matching the filters. `count` is the number of matches, counted up
    to 10 000: past that `count` is 10 000 and `count_capped` true (the list shows "10,000+")."""
    try:
        label = label_of(label, cls)
    except ValueError as exc:
        raise InputError(str(exc), field="cls") from None
    filters = PairFilters(
        status=status,
        label=label,
        has_auto=has_auto,
        has_manual=has_manual,
        iou_below=iou_below,
        disagree=disagree,
        t_from=t_from,
        t_to=t_to,
    )

    def work() -> Response:
        data, next_cursor, total = list_pairs(
            session=session, survey_id=survey_id, filters=filters, limit=limit, cursor=cursor, order=order
        )
        count, capped = count_shown(total)
        # Rows come straight from the database as JSON-ready dicts: encode once, without validating them.
        return FastJSONResponse(
            {"data": data, "next_cursor": next_cursor, "count": count, "count_capped": capped}
        )

    return await run_read(session, work)


@router.get("/api/pairs/{pair_id}")
async def read_pair(pair_id: int, session: SessionDep) -> dict[str, Any]:
    """PairDetail: both frames, every box, IOU matches, misses and azimuth bands, review state."""
    response = await run_read(
        session, lambda: FastJSONResponse(pair_detail(session=session, pair_id=pair_id))
    )
    return response  # type: ignore[return-value]


@router.put("/api/pairs/{pair_id}/review", response_model=ReviewPublic)
def update_review(
    pair_id: int, body: ReviewUpdate, session: WriteSessionDep, user_id: UserIdDep
) -> ReviewPublic:
    pair = set_review(session=session, pair_id=pair_id, data=body, user_id=user_id)
    detail = pair_detail(session=session, pair_id=pair.id)  # type: ignore[arg-type]
    return ReviewPublic(**detail["review"])


@router.post("/api/pairs/{pair_id}/retransfer")
def retransfer(
    pair_id: int, body: RetransferRequest, session: WriteSessionDep, store: ImageStoreDep
) -> dict[str, Any]:
    """Re-run the transfer for this pair from its current optical boxes; answers the new PairDetail."""
    get_pair(session=session, pair_id=pair_id)
    retransfer_pair(
        session=session,
        store=store,
        pair_id=pair_id,
        preset_name=body.preset,
        overrides=body.params or None,
    )
    return pair_detail(session=session, pair_id=pair_id)


@router.post("/api/pairs/{pair_id}/boxes", status_code=status.HTTP_201_CREATED)
def add_box(
    pair_id: int,
    body: BoxCreate,
    session: WriteSessionDep,
    store: ImageStoreDep,
    user_id: UserIdDep,
    names: ActorNamesDep,
) -> dict[str, Any]:
    """Draw a box; an optical box re-runs the transfer and the answer carries `retransfer` (PairDetail)."""
    pair = get_pair(session=session, pair_id=pair_id)
    box = create_box(session=session, pair=pair, data=body, user_id=user_id)
    return box_answer(session=session, store=store, box=box, names=names)


@router.post("/api/pairs/{pair_id}/boxes/{box_id}/propagate")
def propagate(
    pair_id: int,
    box_id: int,
    session: SessionDep,
    store: ImageStoreDep,
    count: int = Query(default=10, ge=1, le=MAX_PROPAGATE, description="how many next pairs to search"),
) -> dict[str, Any]:
    """Proposals for a sonar box's object in the next `count` pairs (re-found near its range and
    bearing, following its motion), in pair order with match scores. Writes nothing: accept them
    through POST /api/pairs/{id}/boxes or POST /api/boxes."""
    return propose_next(session=session, store=store, pair_id=pair_id, box_id=box_id, count=count)
