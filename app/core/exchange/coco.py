"""COCO detection JSON: export (ground truth, optionally a results file) and import.

Category ids are the survey's class order plus one (1-based: 0 often means background), image
ids follow the item order from 1, and ``bbox`` is ``[x, y, w, h]`` in pixel-edge coordinates.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from app.core.boxes import Box
from app.core.errors import InputError
from app.core.exchange.items import (
    ExportItem,
    ExportReport,
    ImportReport,
    check_classes,
    check_unique_stems,
    clip_to_image,
    exportable,
    stem_of,
)
from app.core.geometry import parse_json


def category_ids(classes: Sequence[str]) -> dict[str, int]:
    """Stable COCO category id of each class: its index in the survey's class list plus one."""
    return {name: i + 1 for i, name in enumerate(classes)}


def coco_document(
    items: Sequence[ExportItem], classes: Sequence[str], dropped: list[tuple[str, str]] | None = None
) -> dict[str, Any]:
    """The COCO ground-truth dict for ``items`` (their ``boxes``)."""
    names = check_classes(classes)
    cats = category_ids(names)
    dropped = dropped if dropped is not None else []
    images: list[dict[str, Any]] = []
    annotations: list[dict[str, Any]] = []
    for image_id, item in enumerate(items, start=1):
        images.append(
            {
                "id": image_id,
                "file_name": f"{item.stem}{item.image_path.suffix.lower()}",
                "width": item.width,
                "height": item.height,
                "timestamp_s": item.timestamp_s,
            }
        )
        for _, c in exportable(item.boxes, names, item.width, item.height, stem=item.stem, dropped=dropped):
            ann = {
                "id": len(annotations) + 1,
                "image_id": image_id,
                "category_id": cats[c.label],
                "bbox": [c.x0, c.y0, c.width, c.height],
                "area": c.area,
                "iscrowd": 0,
                "segmentation": [],
            }
            if c.score is not None:
                ann["score"] = float(c.score)
            annotations.append(ann)
    return {
        "info": {"description": "KnOTS Studio export", "version": "1.0"},
        "licenses": [],
        "images": images,
        "annotations": annotations,
        "categories": [{"id": i, "name": n, "supercategory": "object"} for n, i in cats.items()],
    }


def coco_results(
    items: Sequence[ExportItem], predictions: Mapping[str, Sequence[Box]], classes: Sequence[str]
) -> list[dict[str, Any]]:
    """A COCO results list (detections with scores) using the image ids of :func:`coco_document`."""
    cats = category_ids(check_classes(classes))
    out = []
    for image_id, item in enumerate(items, start=1):
        for b in predictions.get(item.stem, []):
            if b.label in cats:
                out.append(
                    {
                        "image_id": image_id,
                        "category_id": cats[b.label],
                        "bbox": [b.x0, b.y0, b.width, b.height],
                        "score": 1.0 if b.score is None else float(b.score),
                    }
                )
    return out


def _write_json_atomic(path: Path, data: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".partial", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(data, fh)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def export_coco(
    items: Sequence[ExportItem],
    path: Path,
    classes: Sequence[str],
    *,
    predictions: Mapping[str, Sequence[Box]] | None = None,
    results_path: Path | None = None,
) -> ExportReport:
    """Write the COCO ground truth to ``path`` and, given ``predictions``, a results file beside it."""
    items = list(items)
    check_unique_stems(items)
    dropped: list[tuple[str, str]] = []
    doc = coco_document(items, classes, dropped)
    path = Path(path)
    _write_json_atomic(path, doc)
    report = ExportReport(
        out=path, n_items=len(items), n_boxes=len(doc["annotations"]), dropped_boxes=dropped
    )
    report.files = [path]
    report.boxes_per_class = {
        c["name"]: sum(1 for a in doc["annotations"] if a["category_id"] == c["id"])
        for c in doc["categories"]
    }
    if predictions is not None:
        rpath = Path(results_path) if results_path else path.with_name(path.stem + "_results.json")
        _write_json_atomic(rpath, coco_results(items, predictions, classes))
        report.files.append(rpath)
    return report


def import_coco(path: Path, frames: Mapping[str, tuple[int, int]], classes: Sequence[str]) -> ImportReport:
    """Read boxes from a COCO detection file; images are matched to frames by file-name stem.

    Categories are matched by name, so any id scheme works; boxes of other categories are
    reported and skipped. A frame whose declared size differs from the survey's is rescaled.
    """
    names = check_classes(classes)
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError("file not found", file=str(path)) from None
    except UnicodeDecodeError:
        raise InputError("not UTF-8 text", file=path.name) from None
    doc = parse_json(text, file=path.name)
    if not isinstance(doc, dict) or not isinstance(doc.get("images"), list):
        raise InputError("not a COCO detection file: no 'images' list", file=path.name, field="images")
    if not isinstance(doc.get("annotations", []), list) or not isinstance(doc.get("categories", []), list):
        raise InputError("'annotations' and 'categories' must be lists", file=path.name, field="annotations")
    cat_names: dict[Any, str] = {}
    for k, c in enumerate(doc.get("categories", [])):
        if not isinstance(c, dict) or "id" not in c or not isinstance(c.get("name"), str):
            raise InputError(f"category {k} needs an 'id' and a 'name'", file=path.name, field="categories")
        cat_names[c["id"]] = c["name"]
    report = ImportReport()
    image_stem: dict[Any, str] = {}
    scale: dict[Any, tuple[float, float]] = {}
    for k, img in enumerate(doc["images"]):
        if not isinstance(img, dict) or "id" not in img or not isinstance(img.get("file_name"), str):
            report.unmatched.append((f"image {k}", "needs an 'id' and a 'file_name'"))
            continue
        stem = stem_of(img["file_name"])
        if stem not in frames:
            report.unmatched.append((img["file_name"], "no frame with this name in the survey"))
            continue
        if stem in report.boxes_by_stem:
            report.unmatched.append(
                (img["file_name"], f"a second image entry for frame {stem!r}; the first one is kept")
            )
            continue
        width, height = frames[stem]
        try:
            sx = width / float(img.get("width") or width)
            sy = height / float(img.get("height") or height)
        except (TypeError, ValueError, ZeroDivisionError):
            sx, sy = 1.0, 1.0
        image_stem[img["id"]] = stem
        scale[img["id"]] = (sx, sy)
        report.boxes_by_stem[stem] = []
        report.matched.append(stem)
    for k, ann in enumerate(doc.get("annotations", [])):
        if not isinstance(ann, dict) or ann.get("image_id") not in image_stem:
            continue
        stem = image_stem[ann["image_id"]]
        name = cat_names.get(ann.get("category_id"))
        if name not in names:
            report.skipped_boxes.append(
                (
                    stem,
                    f"annotation {ann.get('id', k)} has category "
                    f"{ann.get('category_id')!r} ({name}), not one of {names}",
                )
            )
            continue
        try:
            x, y, w, h = (float(v) for v in ann["bbox"])
        except (KeyError, TypeError, ValueError):
            report.skipped_boxes.append((stem, f"annotation {ann.get('id', k)} has no [x, y, w, h] bbox"))
            continue
        sx, sy = scale[ann["image_id"]]
        width, height = frames[stem]
        score = ann.get("score")
        box = clip_to_image(
            Box(
                x * sx,
                y * sy,
                (x + w) * sx,
                (y + h) * sy,
                name,
                float(score) if isinstance(score, int | float) else None,
            ),
            width,
            height,
        )
        if box is None:
            report.skipped_boxes.append((stem, f"annotation {ann.get('id', k)} lies outside the image"))
            continue
        report.boxes_by_stem[stem].append(box)
    return report


__all__ = ["category_ids", "coco_document", "coco_results", "export_coco", "import_coco"]
