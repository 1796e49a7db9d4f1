"""Boxes: edit and delete with optimistic concurrency (stale version -> 409 with `current`), accept."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Response, status
from pydantic import BaseModel, Field

from app.models import BoxCreate, BoxPublic, BoxUpdate, Modality
from app.services.autolabel import retransfer_pair
from app.services.boxes import (
    accept_box,
    box_public,
    create_sonar_boxes,
    delete_box,
    get_box,
    update_box,
    user_names,
)
from app.services.pairs import box_answer
from app.web.deps import ActorNamesDep, ImageStoreDep, SessionDep, UserIdDep, WriteSessionDep

router = APIRouter(prefix="/api/boxes", tags=["boxes"])
MAX_BATCH = 1000


class PairBoxCreate(BoxCreate):
    pair_id: int


class BoxesCreate(BaseModel):
    boxes: list[PairBoxCreate] = Field(min_length=1, max_length=MAX_BATCH)


@router.post("", status_code=status.HTTP_201_CREATED)
def add_boxes(
    body: BoxesCreate, session: WriteSessionDep, user_id: UserIdDep, names: ActorNamesDep
) -> dict[str, Any]:
    """Draw manual sonar boxes on several pairs of one survey in one transaction (accepting the
    proposals of POST /api/pairs/{id}/boxes/{box_id}/propagate); all or none are written."""
    items = [(b.pair_id, BoxCreate(**b.model_dump(exclude={"pair_id"}))) for b in body.boxes]
    boxes = create_sonar_boxes(session=session, items=items, user_id=user_id)
    return {"data": [box_public(b, names) for b in boxes], "count": len(boxes)}


@router.get("/{box_id}", response_model=BoxPublic)
def read_box(box_id: int, session: SessionDep) -> BoxPublic:
    box = get_box(session=session, box_id=box_id)
    return box_public(box, user_names(session, [box]))


@router.patch("/{box_id}")
def edit_box(
    box_id: int,
    body: BoxUpdate,
    session: WriteSessionDep,
    store: ImageStoreDep,
    user_id: UserIdDep,
    names: ActorNamesDep,
) -> dict[str, Any]:
    """Change a box at `version`; an optical box re-runs the transfer (`retransfer` in the answer)."""
    box = update_box(session=session, box_id=box_id, data=body, user_id=user_id)
    return box_answer(session=session, store=store, box=box, names=names)


@router.delete("/{box_id}", status_code=status.HTTP_204_NO_CONTENT)
def remove_box(
    box_id: int, version: int, session: WriteSessionDep, store: ImageStoreDep, user_id: UserIdDep
) -> Response:
    box = delete_box(session=session, box_id=box_id, version=version, user_id=user_id)
    if box.modality == Modality.optical:
        retransfer_pair(session=session, store=store, pair_id=box.pair_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.post("/{box_id}/accept", response_model=BoxPublic, status_code=status.HTTP_201_CREATED)
def accept(box_id: int, session: WriteSessionDep, user_id: UserIdDep, names: ActorNamesDep) -> BoxPublic:
    """Copy an automatic box into a manual one (the automatic box stays for the IOU comparison)."""
    box = accept_box(session=session, box_id=box_id, user_id=user_id)
    return box_public(box, names)
