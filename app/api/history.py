"""Audit trail: a pair's history of box and review changes; restoring a box to an earlier version."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Query
from pydantic import BaseModel, Field

from app.services.history import pair_history, restore_revision
from app.services.pairs import box_answer
from app.web.deps import ActorNamesDep, ImageStoreDep, SessionDep, UserIdDep, WriteSessionDep

router = APIRouter(tags=["history"])


class RestoreRequest(BaseModel):
    version: int | None = Field(
        default=None, description="the box's current version (none if it was deleted)"
    )


@router.get("/api/pairs/{pair_id}/history")
def read_history(
    pair_id: int, session: SessionDep, limit: int = Query(default=200, ge=1, le=1000)
) -> dict[str, Any]:
    """Every box change (create, update, delete, accept, restore) and review change, newest first."""
    data = pair_history(session=session, pair_id=pair_id, limit=limit)
    return {"data": data, "count": len(data)}


@router.post("/api/revisions/{revision_id}/restore")
def restore(
    revision_id: int,
    body: RestoreRequest,
    session: WriteSessionDep,
    store: ImageStoreDep,
    user_id: UserIdDep,
    names: ActorNamesDep,
) -> dict[str, Any]:
    """Put a box back as it was in that revision (a stale `version` gets 409 with the current box).

    An optical box re-runs the transfer, as an edit does, and the answer carries `retransfer`.
    """
    box = restore_revision(session=session, revision_id=revision_id, version=body.version, user_id=user_id)
    return box_answer(session=session, store=store, box=box, names=names)
