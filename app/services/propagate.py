"""A corrected sonar box proposed in the next pairs of its survey (app.core.follow); writes nothing."""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlmodel import Session, col

from app.core.errors import InputError
from app.core.follow import follow_box
from app.image_store import ImageStore
from app.models import Modality, Pair, SonarFrame, Survey
from app.services.autolabel import read_grey
from app.services.boxes import get_box
from app.services.errors import found
from app.services.pairs import get_pair
from app.services.surveys import survey_geometry

MAX_PROPAGATE = 50


def propose_next(
    *, session: Session, store: ImageStore, pair_id: int, box_id: int, count: int
) -> dict[str, Any]:
    """Proposals for box `box_id` of pair `pair_id` in the next `count` pairs of the survey, in pair
    order, each with its match score; where the object was lost, `stopped` says why."""
    if not 1 <= count <= MAX_PROPAGATE:
        raise InputError(f"count must be between 1 and {MAX_PROPAGATE}, got {count}", field="count")
    pair = get_pair(session=session, pair_id=pair_id)
    box = get_box(session=session, box_id=box_id)
    if box.pair_id != pair_id:
        raise InputError(
            f"box {box_id} belongs to pair {box.pair_id}, not pair {pair_id}; propagate it from its own pair",
            field="box_id",
        )
    if box.modality != Modality.sonar:
        raise InputError(
            f"box {box_id} is an optical box; only sonar boxes are followed to the next pings", field="box_id"
        )
    survey = found(session.get(Survey, pair.survey_id), f"survey {pair.survey_id} not found")
    rows = session.execute(
        select(col(Pair.id), col(Pair.index), col(SonarFrame.sha256), col(SonarFrame.ext))
        .join(SonarFrame, col(SonarFrame.id) == col(Pair.sonar_frame_id))
        .where(col(Pair.survey_id) == pair.survey_id, col(Pair.index) > pair.index)
        .order_by(col(Pair.index))
        .limit(count)
    ).all()
    first = session.get(SonarFrame, pair.sonar_frame_id)
    assert first is not None, "a pair's sonar frame exists (foreign key)"
    # Frames are read as the track reaches them: a track lost early reads no more of them.
    frames = (read_grey(store.path(sha, ext)) for _, _, sha, ext in rows)
    track = follow_box(
        (box.x0, box.y0, box.x1, box.y1),
        read_grey(store.path(first.sha256, first.ext)),
        frames,
        survey_geometry(survey),
    )
    proposals = [
        {
            "pair_id": rows[p.frame][0],
            "index": rows[p.frame][1],
            "modality": Modality.sonar.value,
            "cls": box.label,
            "x0": round(p.box[0], 2),
            "y0": round(p.box[1], 2),
            "x1": round(p.box[2], 2),
            "y1": round(p.box[3], 2),
            "score": round(p.score, 4),
        }
        for p in track.proposals
    ]
    stopped_at = rows[track.stopped_frame][0] if track.stopped_frame is not None else None
    stopped = track.stopped
    if stopped is None and len(rows) < count:
        stopped = f"the survey ends after {len(rows)} more pair(s)"
    return {
        "pair_id": pair_id,
        "box_id": box_id,
        "count": count,
        "proposals": proposals,
        "stopped": stopped,
        "stopped_pair_id": stopped_at,
    }

