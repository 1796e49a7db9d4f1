"""Survey data for the exchange formats: export items from the database, imported boxes into it."""

from __future__ import annotations

import zipfile
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

from sqlalchemy import select
from sqlalchemy.orm import InstrumentedAttribute
from sqlmodel import Session, col

from app.core.boxes import Box as CoreBox
from app.core.errors import InputError
from app.core.exchange import ExportItem, ImportReport
from app.image_store import ImageStore
from app.models import (
    Box,
    BoxSource,
    Modality,
    OpticalFrame,
    Pair,
    ReviewStatus,
    SonarFrame,
    Survey,
    utcnow,
)
from app.services.boxes import box_ids_by_pair, box_row, replace_boxes
from app.services.surveys import survey_classes, survey_geometry

IMPORT_MAX_BYTES = 1024**3  # an uploaded file; a zipped YOLO folder may expand to 4x this

BOX_CHOICES = ("auto", "manual", "reviewed_else_auto")
FORMATS = ("yolo", "labelstudio", "coco")


@dataclass
class PairRow:
    pair_id: int
    index: int
    stem: str
    timestamp_s: float
    sonar_path: Path
    optical_path: Path
    is_manual: bool
    optical_frame_id: int = 0
    optical_stem: str = ""
    optical_timestamp_s: float = 0.0


def _stem(file: str) -> str:
    base = file.rsplit("/", 1)[-1]
    dot = base.rfind(".")
    return base[:dot] if dot > 0 else base


def _stems(files: Sequence[str]) -> list[str]:
    """File stems, unique within the survey (prefixed with the position when two would clash)."""
    stems = [_stem(f) for f in files]
    if len(set(stems)) == len(stems):
        return stems
    return [f"{i:06d}_{s}" for i, s in enumerate(stems)]


def frame_stems(*, session: Session, survey_id: int) -> tuple[dict[int, str], dict[int, str]]:
    """Sonar stem per pair id and optical stem per optical frame id, unique within the survey."""
    names = session.execute(
        select(col(Pair.id), col(SonarFrame.file), col(OpticalFrame.id), col(OpticalFrame.file))
        .join(SonarFrame, col(SonarFrame.id) == Pair.sonar_frame_id)
        .join(OpticalFrame, col(OpticalFrame.id) == Pair.optical_frame_id)
        .where(col(Pair.survey_id) == survey_id)
        .order_by(col(Pair.index))
    ).all()
    stems = dict(zip([r[0] for r in names], _stems([r[1] for r in names]), strict=True))
    optical_files = dict(sorted({(r[2], r[3]) for r in names}))
    optical_stems = dict(zip(optical_files, _stems(list(optical_files.values())), strict=True))
    return stems, optical_stems


def pair_rows(
    *,
    session: Session,
    store: ImageStore,
    survey_id: int,
    pair_ids: Sequence[int] | None = None,
    stems: tuple[dict[int, str], dict[int, str]] | None = None,
) -> list[PairRow]:
    """Pairs in time order with their frame files and whether a person labelled them.

    Stems are unique over the whole survey; pass ``stems`` (from :func:`frame_stems`) to reuse them
    across many calls, as a job's chunks do.
    """
    sonar_stems, optical_stems = (
        stems if stems is not None else frame_stems(session=session, survey_id=survey_id)
    )
    # The class attributes are InstrumentedAttributes at run time; the models annotate the row values.
    columns = cast("tuple[InstrumentedAttribute[Any], ...]", (
        Pair.id,
        Pair.index,
        Pair.status,
        Pair.n_manual,
        SonarFrame.sha256,
        SonarFrame.ext,
        SonarFrame.timestamp_s,
        OpticalFrame.sha256,
        OpticalFrame.ext,
        OpticalFrame.id,
        OpticalFrame.timestamp_s,
    ))
    base = (
        select(*columns)
        .join(SonarFrame, col(SonarFrame.id) == Pair.sonar_frame_id)
        .join(OpticalFrame, col(OpticalFrame.id) == Pair.optical_frame_id)
        .where(col(Pair.survey_id) == survey_id)
    )
    if pair_ids is None:
        rows = list(session.execute(base.order_by(col(Pair.index))).all())
    else:
        ids = list(pair_ids)
        rows = []
        for start in range(0, len(ids), 900):  # SQLite's bound-parameter limit
            rows.extend(session.execute(base.where(col(Pair.id).in_(ids[start : start + 900]))).all())
        rows.sort(key=lambda r: r[1])
    out = []
    for pid, index, status, n_manual, s_sha, s_ext, t_s, o_sha, o_ext, o_id, o_t in rows:
        out.append(
            PairRow(
                pid,
                index,
                sonar_stems[pid],
                float(t_s),
                store.path(s_sha, s_ext),
                store.path(o_sha, o_ext),
                status == ReviewStatus.reviewed or n_manual > 0,
                o_id,
                optical_stems[o_id],
                float(o_t),
            )
        )
    return out


def sonar_boxes(
    *, session: Session, pair_ids: Sequence[int], sources: Sequence[BoxSource]
) -> dict[int, dict[BoxSource, list[CoreBox]]]:
    """Sonar boxes of the given pairs, by pair and source; an automatic box scores its confidence."""
    out: dict[int, dict[BoxSource, list[CoreBox]]] = defaultdict(lambda: defaultdict(list))
    ids = list(pair_ids)
    for start in range(0, len(ids), 900):  # SQLite's bound-parameter limit
        rows = session.execute(
            select(
                col(Box.pair_id), col(Box.source), col(Box.x0), col(Box.y0), col(Box.x1), col(Box.y1),
                col(Box.label), col(Box.score), col(Box.confidence),
            )
            .where(
                col(Box.pair_id).in_(ids[start : start + 900]),
                col(Box.modality) == Modality.sonar,
                col(Box.source).in_(list(sources)),
            )
            .order_by(col(Box.id))
        ).all()
        for pid, source, x0, y0, x1, y1, label, score, confidence in rows:
            # An automatic box's score in exports is its transfer confidence (when it has one).
            score = confidence if confidence is not None else score
            out[pid][BoxSource(source)].append(CoreBox(x0, y0, x1, y1, label, score))
    return out


def select_pairs(rows: Sequence[PairRow], choice: str) -> list[PairRow]:
    """The pairs an export with this box choice contains (manual: only the ones a person labelled)."""
    if choice not in BOX_CHOICES:
        raise InputError(f"'boxes' must be one of {', '.join(BOX_CHOICES)}, got {choice!r}", field="boxes")
    return [r for r in rows if r.is_manual] if choice == "manual" else list(rows)


def export_items(
    *, session: Session, survey: Survey, rows: Sequence[PairRow], choice: str, test_manual: bool = False
) -> list[ExportItem]:
    """One ExportItem per pair with the chosen boxes (manual ones for pairs held out as test)."""
    geometry = survey_geometry(survey)
    boxes = sonar_boxes(
        session=session, pair_ids=[r.pair_id for r in rows], sources=[BoxSource.auto, BoxSource.manual]
    )
    items = []
    for r in rows:
        by_source = boxes.get(r.pair_id, {})
        auto, manual = list(by_source.get(BoxSource.auto, [])), list(by_source.get(BoxSource.manual, []))
        use_manual = choice == "manual" or (r.is_manual and (choice == "reviewed_else_auto" or test_manual))
        items.append(
            ExportItem(
                stem=r.stem,
                image_path=r.sonar_path,
                width=survey.sonar_width,
                height=survey.sonar_height,
                timestamp_s=r.timestamp_s,
                boxes=manual if use_manual else auto,
                is_manual=r.is_manual,
                geometry=geometry,
                auto_boxes=auto if use_manual else None,
                optical_path=r.optical_path,
            )
        )
    return items


def optical_export_items(*, session: Session, survey: Survey, rows: Sequence[PairRow]) -> list[ExportItem]:
    """One item per optical frame of the pairs, labelled with its imported and reviewer-drawn boxes.

    Optical detections are left out: training a detector on its own output teaches it nothing.
    """
    first: dict[int, PairRow] = {}
    for r in rows:
        first.setdefault(r.optical_frame_id, r)
    ids = [r.pair_id for r in first.values()]
    boxes: dict[int, dict[BoxSource, list[CoreBox]]] = defaultdict(lambda: defaultdict(list))
    for start in range(0, len(ids), 900):
        for pid, source, x0, y0, x1, y1, label in session.execute(
            select(
                col(Box.pair_id), col(Box.source), col(Box.x0), col(Box.y0), col(Box.x1), col(Box.y1),
                col(Box.label),
            )
            .where(
                col(Box.pair_id).in_(ids[start : start + 900]),
                col(Box.modality) == Modality.optical,
                col(Box.source).in_([BoxSource.imported, BoxSource.manual]),
            )
            .order_by(col(Box.id))
        ).all():
            boxes[pid][BoxSource(source)].append(CoreBox(x0, y0, x1, y1, label))
    items = []
    for r in first.values():
        by_source = boxes.get(r.pair_id, {})
        manual = list(by_source.get(BoxSource.manual, []))
        # A reviewer's optical boxes are the corrected set; the bundle's labels stand in otherwise.
        chosen = manual or list(by_source.get(BoxSource.imported, []))
        items.append(
            ExportItem(
                stem=r.optical_stem,
                image_path=r.optical_path,
                width=survey.optical_width,
                height=survey.optical_height,
                timestamp_s=r.optical_timestamp_s,
                boxes=chosen,
                is_manual=bool(manual),
            )
        )
    return items


def import_frames(
    *, session: Session, survey: Survey, modality: Modality
) -> tuple[dict[str, tuple[int, int]], dict[str, list[int]]]:
    """Frame stems the importers match against (with sizes) and the pairs of each frame."""
    frame = SonarFrame if modality == Modality.sonar else OpticalFrame
    key = Pair.sonar_frame_id if modality == Modality.sonar else Pair.optical_frame_id
    rows = session.execute(
        select(col(frame.id), col(frame.file))
        .where(col(frame.survey_id) == survey.id)
        .order_by(col(frame.position))
    ).all()
    stems = dict(zip([r[0] for r in rows], _stems([r[1] for r in rows]), strict=True))
    size = (
        (survey.sonar_width, survey.sonar_height)
        if modality == Modality.sonar
        else (survey.optical_width, survey.optical_height)
    )
    pairs: dict[str, list[int]] = defaultdict(list)
    for pid, fid in session.execute(
        select(col(Pair.id), col(key)).where(col(Pair.survey_id) == survey.id)
    ).all():
        pairs[stems[fid]].append(pid)
    return {s: size for s in stems.values()}, pairs


def store_imported(
    *,
    session: Session,
    survey: Survey,
    report: ImportReport,
    pairs_by_stem: dict[str, list[int]],
    modality: Modality,
    source: BoxSource,
    user_id: int | None,
    replace: bool = False,
) -> dict[str, Any]:
    """Write imported boxes in one transaction; returns counts. Manual boxes are never replaced silently.

    ``imported`` boxes replace earlier imported boxes of the same pairs (re-importing is safe);
    ``manual`` boxes are added to pairs without manual boxes, or replace them with ``replace``.
    """
    if source not in (BoxSource.imported, BoxSource.manual):
        raise InputError("imported boxes are stored as 'imported' or 'manual'", field="source")
    assert survey.id is not None, "a stored survey has an id"
    classes = survey_classes(session=session, survey_id=survey.id)
    geometry = survey_geometry(survey) if modality == Modality.sonar else None
    targets = {stem: pairs_by_stem.get(stem, []) for stem in report.boxes_by_stem}
    labelled = box_ids_by_pair(
        session=session,
        pair_ids=[pid for pids in targets.values() for pid in pids],
        source=source,
        modality=modality,
    )
    now = utcnow()
    rows: list[dict[str, Any]] = []
    touched: list[int] = []
    skipped: list[tuple[str, str]] = []
    for stem, boxes in report.boxes_by_stem.items():
        for pid in targets[stem]:
            if pid in labelled and source == BoxSource.manual and not replace:
                skipped.append(
                    (stem, "the pair already has manual boxes; import with replace=true to replace them")
                )
                continue
            touched.append(pid)
            rows.extend(
                box_row(pair_id=pid, survey_id=survey.id, modality=modality, source=source, box=b,
                        geometry=geometry, user_id=user_id, now=now)
                for b in boxes
                if b.label in classes
            )
    replace_boxes(
        session=session,
        pair_ids=touched,
        source=source,
        modality=modality,
        rows=rows,
        # Manual boxes keep an audit trail; imported ones are labels that come and go wholesale.
        action="import" if source == BoxSource.manual else None,
        user_id=user_id,
    )
    session.commit()
    return {"boxes": len(rows), "pairs": len(set(touched)), "skipped_pairs": [list(s) for s in skipped]}


def read_import(
    path: Path,
    fmt: str,
    *,
    survey: Survey,
    modality: Modality,
    frames: dict[str, tuple[int, int]],
    classes: list[str],
    work: Path,
    ls_source: str = "annotations",
    view: str = "polar",
) -> ImportReport:
    """Read boxes to import (the endpoint and `knots import --survey` alike): a Label Studio export,
    a YOLO label folder or its .zip (unpacked under `work`), or a COCO JSON file.

    `view="fan"`: YOLO labels drawn on the fan images of a fan-view export, mapped to polar boxes.
    """
    from app.core.bundle import safe_extract_zip
    from app.core.exchange import import_coco, import_labelstudio, import_yolo

    if view not in ("polar", "fan"):
        raise InputError("view must be polar or fan", field="view")
    if view == "fan" and (fmt != "yolo" or modality != Modality.sonar):
        raise InputError(
            "view=fan is for YOLO labels drawn on fan sonar images; leave it out", field="view"
        )
    if fmt == "labelstudio":
        return import_labelstudio(path, frames, classes, source=ls_source)
    if fmt == "coco":
        if zipfile.is_zipfile(path):
            raise InputError("send the COCO .json file itself, not a .zip", field="format")
        return import_coco(path, frames, classes)
    if fmt != "yolo":
        raise InputError("format must be labelstudio, yolo or coco", field="format")
    folder = path
    if not path.is_dir():
        # YOLO label files come as a .zip of a folder (an export, Label Studio's YOLO export, labels/)
        if not zipfile.is_zipfile(path):
            raise InputError("send YOLO labels as a .zip of their folder", field="format")
        folder = work / "labels"
        folder.mkdir()
        safe_extract_zip(path, folder, max_total_bytes=4 * IMPORT_MAX_BYTES)
    if view == "fan":
        geometries = dict.fromkeys(frames, survey_geometry(survey))
        return import_yolo(folder, frames, classes, view="fan", geometries=geometries)
    return import_yolo(folder, frames, classes)
