"""Label Studio: task JSON (predictions = automatic boxes, annotations = manual ones), configs, import.

One task per sonar frame. Region values are percentages of the image with (x, y) the top-left
corner, ``rotation`` 0, and ``original_width``/``original_height`` on every result, as Label
Studio exports them. Class ids are pinned with ``category`` attributes in the config so Label
Studio's own YOLO/COCO converters keep the survey's class order.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
import time
import zipfile
import zlib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, unquote, urlparse
from xml.sax.saxutils import quoteattr

from app.core.boxes import Box
from app.core.errors import InputError
from app.core.exchange.items import (
    ExportItem,
    ExportReport,
    ImportReport,
    Progress,
    check_classes,
    check_unique_stems,
    clip_to_image,
    exportable,
    stem_of,
)
from app.core.geometry import parse_json

COLOURS = ["#2ca02c", "#1f77b4", "#ff7f0e", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf"]
FROM_NAME = "label"
TO_NAME = "image"
IMAGE_FOLDER = "images"
# How Label Studio serves a local file: ?d= is relative to LABEL_STUDIO_LOCAL_FILES_DOCUMENT_ROOT.
DEFAULT_IMAGE_ROOT = f"/data/local-files/?d={IMAGE_FOLDER}"


def image_name(item: ExportItem) -> str:
    """The sonar frame's file name inside an export's ``images/`` folder."""
    return f"{item.stem}{item.image_path.suffix.lower()}"


def optical_name(item: ExportItem) -> str:
    """The paired optical frame's name inside ``images/`` (named after the sonar frame)."""
    assert item.optical_path is not None
    return f"optical/{item.stem}{item.optical_path.suffix.lower()}"


def local_files_url(image_root_url: str, name: str) -> str:
    """``<image_root_url>/<name>``: with the default root, a Label Studio local-files URL."""
    return f"{image_root_url.rstrip('/')}/{name}"


def labeling_config(classes: Sequence[str]) -> str:
    """The sonar-only labeling config: one image, axis-aligned rectangles, ids pinned by category."""
    labels = "\n".join(
        f'    <Label value={quoteattr(name)} background="{COLOURS[i % len(COLOURS)]}" category="{i}"/>'
        for i, name in enumerate(classes)
    )
    return (
        "<View>\n"
        f'  <Image name="{TO_NAME}" value="$image" zoom="true"/>\n'
        f'  <RectangleLabels name="{FROM_NAME}" toName="{TO_NAME}" canRotate="false">\n'
        f"{labels}\n"
        "  </RectangleLabels>\n"
        "</View>\n"
    )


def paired_labeling_config(classes: Sequence[str]) -> str:
    """The optical frame (read-only, ``$optical``) beside the sonar frame that is labelled.

    Label Studio's converters refuse COCO/YOLO for configs with two data keys, so export from
    a project using this config as JSON and import that with :func:`import_labelstudio`.
    """
    labels = "\n".join(
        f'      <Label value={quoteattr(name)} background="{COLOURS[i % len(COLOURS)]}" category="{i}"/>'
        for i, name in enumerate(classes)
    )
    return (
        "<View>\n"
        '  <View style="display: flex; gap: 8px; align-items: flex-start">\n'
        '    <View style="flex: 1">\n'
        '      <Header value="Optical"/>\n'
        '      <Image name="optical" value="$optical" zoom="true"/>\n'
        "    </View>\n"
        '    <View style="flex: 1">\n'
        '      <Header value="Sonar"/>\n'
        f'      <Image name="{TO_NAME}" value="$image" zoom="true"/>\n'
        "    </View>\n"
        "  </View>\n"
        f'  <RectangleLabels name="{FROM_NAME}" toName="{TO_NAME}" canRotate="false">\n'
        f"{labels}\n"
        "  </RectangleLabels>\n"
        "</View>\n"
    )


def _region(box: Box, width: int, height: int, region_id: str) -> dict[str, Any]:
    out: dict[str, Any] = {
        "id": region_id,
        "type": "rectanglelabels",
        "from_name": FROM_NAME,
        "to_name": TO_NAME,
        "original_width": width,
        "original_height": height,
        "image_rotation": 0,
        "value": {
            "x": box.x0 / width * 100.0,
            "y": box.y0 / height * 100.0,
            "width": (box.x1 - box.x0) / width * 100.0,
            "height": (box.y1 - box.y0) / height * 100.0,
            "rotation": 0,
            "rectanglelabels": [box.label],
        },
    }
    if box.score is not None:
        out["score"] = float(box.score)
    return out


def _regions(
    boxes: Sequence[Box], item: ExportItem, prefix: str, names: Sequence[str], dropped: list[tuple[str, str]]
) -> list[dict[str, Any]]:
    kept = exportable(boxes, names, item.width, item.height, stem=item.stem, dropped=dropped)
    return [_region(clipped, item.width, item.height, f"{prefix}{k}") for k, clipped in kept]


def labelstudio_tasks(
    items: Sequence[ExportItem],
    classes: Sequence[str],
    *,
    image_url: Callable[[ExportItem], str],
    optical_url: Callable[[ExportItem], str] | None = None,
    model_version: str = "knots-default",
    dropped: list[tuple[str, str]] | None = None,
) -> list[dict[str, Any]]:
    """Task dicts, one per frame: automatic boxes as predictions, manual boxes as an annotation."""
    names = check_classes(classes)
    dropped = dropped if dropped is not None else []
    tasks = []
    for n, item in enumerate(items):
        auto = item.auto_boxes if item.is_manual else item.boxes
        data: dict[str, Any] = {"image": image_url(item), "stem": item.stem, "timestamp_s": item.timestamp_s}
        if optical_url is not None and item.optical_path is not None:
            data["optical"] = optical_url(item)
        task: dict[str, Any] = {"data": data}
        if auto:
            result = _regions(auto, item, f"{n}a", names, dropped)
            scores = [r["score"] for r in result if "score" in r]
            prediction: dict[str, Any] = {"model_version": model_version, "result": result}
            if scores:
                prediction["score"] = sum(scores) / len(scores)
            task["predictions"] = [prediction]
        if item.is_manual:
            task["annotations"] = [
                {
                    "result": _regions(item.boxes, item, f"{n}m", names, dropped),
                    "ground_truth": False,
                    "was_cancelled": False,
                }
            ]
        tasks.append(task)
    return tasks


def export_labelstudio(
    items: Sequence[ExportItem],
    out: Path,
    classes: Sequence[str],
    *,
    image_url: Callable[[ExportItem], str] | None = None,
    optical_url: Callable[[ExportItem], str] | None = None,
    bundle_images: bool = False,
    image_root_url: str = DEFAULT_IMAGE_ROOT,
    model_version: str = "knots-default",
    progress: Progress | None = None,
) -> ExportReport:
    """Write ``tasks.json``, ``config.xml`` and ``config_paired.xml`` to a folder or a ``.zip``.

    Image URLs come from ``image_url(item)``; by default ``<image_root_url>/<file name>``, which
    is how Label Studio serves local files, and ``bundle_images`` puts the images in the
    output under ``images/`` (optical frames under ``images/optical/``).
    """
    t_start = time.perf_counter()
    names = check_classes(classes)
    items = list(items)
    check_unique_stems(items)
    out = Path(out)
    as_zip = out.suffix.lower() == ".zip"
    if out.exists() and (as_zip or any(out.iterdir())):
        raise InputError("output exists; choose a new file or an empty folder", file=str(out))

    url = image_url or (lambda item: local_files_url(image_root_url, image_name(item)))
    opt_url = optical_url or (lambda item: local_files_url(image_root_url, optical_name(item)))
    dropped: list[tuple[str, str]] = []
    tasks = labelstudio_tasks(
        items, names, image_url=url, optical_url=opt_url, model_version=model_version, dropped=dropped
    )
    documents = {
        "tasks.json": json.dumps(tasks, indent=1),
        "config.xml": labeling_config(names),
        "config_paired.xml": paired_labeling_config(names),
    }
    images: list[tuple[Path, str]] = []
    if bundle_images:
        for item in items:
            images.append((item.image_path, f"{IMAGE_FOLDER}/{image_name(item)}"))
            if item.optical_path is not None:
                images.append((item.optical_path, f"{IMAGE_FOLDER}/{optical_name(item)}"))
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=out.name + ".", suffix=".partial", dir=out.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        if as_zip:
            with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
                for name, text in documents.items():
                    zf.writestr(name, text)
                for n, (src, arc) in enumerate(images):
                    # Images are already compressed; storing them avoids slow, useless deflate.
                    zf.write(src, arc, compress_type=zipfile.ZIP_STORED)
                    if progress is not None and n % 256 == 0:
                        progress(n + 1, len(images))
            tmp.replace(out)
        else:
            tmp.unlink()
            tmp.mkdir()
            for name, text in documents.items():
                (tmp / name).write_text(text)
            for n, (src, arc) in enumerate(images):
                dst = tmp / arc
                dst.parent.mkdir(parents=True, exist_ok=True)
                try:
                    os.link(src, dst)
                except OSError:
                    shutil.copyfile(src, dst)
                if progress is not None and n % 256 == 0:
                    progress(n + 1, len(images))
            if out.exists():
                out.rmdir()
            tmp.rename(out)
    except BaseException:
        if tmp.is_dir():
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            tmp.unlink(missing_ok=True)
        raise
    n_boxes = sum(
        len(r.get("result", []))
        for t in tasks
        for key in ("predictions", "annotations")
        for r in t.get(key, [])
    )
    report = ExportReport(out=out, n_items=len(items), n_boxes=n_boxes, dropped_boxes=dropped)
    report.files = [out / n for n in documents] if not as_zip else [out]
    report.elapsed_s = time.perf_counter() - t_start
    if progress is not None:
        progress(len(items), len(items))
    return report


# --- import -------------------------------------------------------------------------------

_UPLOAD_PREFIX = re.compile(r"^[0-9a-f]{8}-")  # Label Studio prefixes uploaded files with a hash


def _task_stem(task: Mapping[str, Any], frames: Mapping[str, Any]) -> tuple[str | None, str]:
    """The frame a task belongs to, and the name to report it by."""
    data = task.get("data") or {}
    if not isinstance(data, dict):
        return None, str(task.get("id", "?"))
    if isinstance(data.get("stem"), str) and data["stem"] in frames:
        return data["stem"], data["stem"]
    image = data.get("image")
    if not isinstance(image, str):
        return None, str(task.get("id", "?"))
    parsed = urlparse(image)
    path = parse_qs(parsed.query).get("d", [parsed.path])[0]
    stem = stem_of(unquote(path))
    if stem in frames:
        return stem, image
    bare = _UPLOAD_PREFIX.sub("", stem)
    if bare in frames:
        return bare, image
    return None, image


def _pick_result(task: Mapping[str, Any], source: str) -> list[dict[str, Any]] | None:
    """The result list to read: the latest kept annotation, or the first prediction."""
    if source == "annotations":
        kept = [
            a
            for a in task.get("annotations") or []
            if isinstance(a, dict) and not a.get("was_cancelled") and not a.get("skipped")
        ]
        if not kept:
            return None
        latest = max(kept, key=lambda a: str(a.get("updated_at") or a.get("created_at") or ""))
        return list(latest.get("result") or [])
    preds = [p for p in task.get("predictions") or [] if isinstance(p, dict)]
    return list(preds[0].get("result") or []) if preds else None


TASKS_MAX_BYTES = 1024**3  # the largest task list read from a .zip (its declared size is not trusted)


def _load_tasks(path: Path) -> list[Any]:
    """The task list of a Label Studio JSON export, or of a .zip holding one (`tasks.json`, as our
    export writes it, else its only .json). The file's content decides, not its name: an upload is
    saved without a suffix."""
    path = Path(path)
    try:
        text = _zipped_tasks(path) if zipfile.is_zipfile(path) else path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError("file not found", file=str(path)) from None
    except (UnicodeDecodeError, zipfile.BadZipFile, zlib.error, EOFError) as exc:
        raise InputError(f"cannot read: {exc}", file=path.name) from None
    data = parse_json(text, file=path.name)
    if isinstance(data, dict):
        data = [data]
    if not isinstance(data, list):
        raise InputError("expected a list of Label Studio tasks", file=path.name)
    return data


def _zipped_tasks(path: Path) -> str:
    with zipfile.ZipFile(path) as zf:
        names = [n for n in zf.namelist() if not n.endswith("/")]
        name = next((n for n in names if n.rsplit("/", 1)[-1] == "tasks.json"), None) or next(
            (n for n in names if n.lower().endswith(".json")), None
        )
        if name is None:
            raise InputError("the .zip holds no JSON task list (tasks.json)", file=path.name)
        with zf.open(name) as handle:
            data = handle.read(TASKS_MAX_BYTES + 1)
        if len(data) > TASKS_MAX_BYTES:
            raise InputError(f"{name} expands past {TASKS_MAX_BYTES} bytes", file=path.name)
        return data.decode("utf-8-sig")


def import_labelstudio(
    json_path: Path,
    frames: Mapping[str, tuple[int, int]],
    classes: Sequence[str],
    *,
    source: str = "annotations",
    progress: Progress | None = None,
) -> ImportReport:
    """Read rectangle regions from a Label Studio JSON export (or our tasks.json / .zip).

    ``source`` is "annotations" (the latest annotation not cancelled or skipped, as Label
    Studio's converters choose it) or "predictions". Tasks are matched to frames by
    ``data.stem`` or by the image file name (with Label Studio's upload prefix removed).
    Percentages are taken of the frame's own size.
    """
    names = check_classes(classes)
    if source not in ("annotations", "predictions"):
        raise InputError(f"source must be 'annotations' or 'predictions', got {source!r}", field="source")
    tasks = _load_tasks(Path(json_path))
    report = ImportReport()
    for n, task in enumerate(tasks):
        if not isinstance(task, dict):
            report.unmatched.append((f"task {n}", "not a JSON object"))
            continue
        stem, shown = _task_stem(task, frames)
        if stem is None:
            report.unmatched.append((shown, "no frame with this image name in the survey"))
            continue
        result = _pick_result(task, source)
        if result is None:
            report.unmatched.append((shown, f"the task has no {source}"))
            continue
        width, height = frames[stem]
        boxes: list[Box] = []
        for region in result:
            if not isinstance(region, dict) or region.get("type") not in ("rectanglelabels", "rectangle"):
                continue
            value = region.get("value") or {}
            rid = region.get("id")
            try:
                labels = value.get("rectanglelabels") or []
                x, y = float(value["x"]), float(value["y"])
                w, h = float(value["width"]), float(value["height"])
            except (KeyError, TypeError, ValueError):
                report.skipped_boxes.append((shown, f"region {rid!r} lacks numeric x, y, width, height"))
                continue
            if float(value.get("rotation") or 0) != 0:
                report.skipped_boxes.append(
                    (shown, f"region {rid!r} is rotated; only axis-aligned boxes are kept")
                )
                continue
            if not labels or labels[0] not in names:
                report.skipped_boxes.append(
                    (shown, f"region {rid!r} has class {labels!r}, not one of {names}")
                )
                continue
            score = region.get("score")
            box = Box(
                x / 100.0 * width,
                y / 100.0 * height,
                (x + w) / 100.0 * width,
                (y + h) / 100.0 * height,
                labels[0],
                float(score) if isinstance(score, int | float) else None,
            )
            clipped = clip_to_image(box, width, height)
            if clipped is None:
                report.skipped_boxes.append((shown, f"region {rid!r} lies outside the image"))
                continue
            boxes.append(clipped)
        if stem in report.boxes_by_stem:
            report.unmatched.append((shown, f"a second task for frame {stem!r}; the first one is kept"))
            continue
        report.boxes_by_stem[stem] = boxes
        report.matched.append(stem)
        if progress is not None:
            progress(n + 1, len(tasks))
    return report


__all__ = [
    "export_labelstudio",
    "import_labelstudio",
    "labeling_config",
    "labelstudio_tasks",
    "paired_labeling_config",
]
