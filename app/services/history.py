"""A pair's audit trail (box and review revisions) and restoring a box to an earlier version."""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlmodel import Session, col

from app.core.errors import InputError
from app.models import Box, BoxRevision, BoxSource, BoxUpdate, Modality, Pair, User
from app.services.boxes import restore_deleted_box, state_label, update_box
from app.services.errors import ConflictError, NotFoundError, found

RESTORABLE_SOURCES = {BoxSource.manual.value, BoxSource.imported.value, BoxSource.optical_detection.value}
MODALITIES = {m.value for m in Modality}


def pair_history(*, session: Session, pair_id: int, limit: int = 200) -> list[dict[str, Any]]:
    """The pair's revisions, newest first, with the user's name and whether each can be restored."""
    if session.get(Pair, pair_id) is None:
        raise NotFoundError(f"pair {pair_id} not found")
    rows = session.execute(
        select(BoxRevision, col(User.name))
        .outerjoin(User, col(User.id) == col(BoxRevision.user_id))
        .where(col(BoxRevision.pair_id) == pair_id)
        .order_by(col(BoxRevision.id).desc())
        .limit(limit)
    ).all()
    out = []
    for revision, user_name in rows:
        state = _state_of(revision)
        out.append(
            {
                "id": revision.id,
                "box_id": revision.box_id,
                "action": revision.action,
                "user": user_name,
                "at": revision.at.isoformat(),
                "before": revision.before,
                "after": revision.after,
                "restorable": state is not None
                and state.get("source") in RESTORABLE_SOURCES
                and state.get("modality") in MODALITIES,
            }
        )
    return out


def _state_of(revision: BoxRevision) -> dict[str, Any] | None:
    """The box state a revision leads to (for a delete: the state it removed)."""
    if revision.box_id is None:
        return None
    return revision.after if revision.after is not None else revision.before


def restore_revision(*, session: Session, revision_id: int, version: int | None, user_id: int | None) -> Box:
    """Bring a box back to the state of `revision_id`: an edit at `version`, or re-creation if deleted."""
    missing = f"revision {revision_id} not found; see GET /api/pairs/{{id}}/history"
    revision = found(session.get(BoxRevision, revision_id), missing)
    state = _state_of(revision)
    if state is None:
        raise InputError(
            "a review-status revision cannot be restored; set the status on the pair", field="id"
        )
    if state.get("source") not in RESTORABLE_SOURCES:
        raise InputError(
            f"revision {revision_id} shows a {state.get('source')} box; accept it as manual instead",
            field="id",
        )
    if state.get("modality") not in MODALITIES:
        # Only imports before the one snapshot shape wrote these, for boxes since deleted.
        raise InputError(
            f"revision {revision_id} does not record whether its box was sonar or optical; draw it again",
            field="id",
        )
    box_id = revision.box_id
    assert box_id is not None
    existing = session.get(Box, box_id)
    if existing is not None:
        if version is None:
            raise InputError(
                f"box {box_id} exists: send its current version to restore over it", field="version"
            )
        data = BoxUpdate(
            version=version,
            label=state_label(state),
            x0=state["x0"],
            y0=state["y0"],
            x1=state["x1"],
            y1=state["y1"],
        )
        return update_box(session=session, box_id=box_id, data=data, user_id=user_id, action="restore")
    if version is not None and version != 0:
        current = {"deleted": True, "box_id": box_id}
        raise ConflictError(f"box {box_id} is deleted; send version 0 (or none) to bring it back", current)
    return restore_deleted_box(
        session=session, box_id=box_id, pair_id=revision.pair_id, state=state, user_id=user_id
    )
