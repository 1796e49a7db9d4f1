"""Ultralytics YOLO detection data sets: export (trainable as written) and import of label folders.

Layout written::

    data.yaml                 train, val[, test], names (the survey's class order); no ``path``
    images/{train,val,test}/<stem>.<ext>
    labels/{train,val,test}/<stem>.txt   "class cx cy w h", normalised, 6 decimals

Polar exports hard-link (or copy) the stored images untouched; fan exports render each frame
with ``polar_to_fan`` and map its boxes with ``polar_box_to_fan``.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Literal

import cv2

from app.core.boxes import Box, parse_yolo
from app.core.errors import InputError, Problem
from app.core.exchange.items import (
    ExportItem,
    ExportReport,
    ImportReport,
    Progress,
    check_classes,
    check_unique_stems,
    exportable,
    stem_of,
)
from app.core.exchange.split import split_by_time
from app.core.geometry import SonarGeometry, fan_box_to_polar, fan_layout, polar_box_to_fan, polar_to_fan

View = Literal["polar", "fan"]

# Ultralytics' IMG_FORMATS: other suffixes are silently ignored by its loader.
IMAGE_SUFFIXES = {".bmp", ".dng", ".jpeg", ".jpg", ".mpo", ".png", ".tif", ".tiff", ".webp", ".pfm", ".heic"}


def yolo_label_text(boxes: Sequence[Box], width: float, height: float, class_index: Mapping[str, int]) -> str:
    """YOLO lines for an Ultralytics label file: exactly 5 columns (no score), clipped to [0, 1]."""
    lines = []
    for b in boxes:
        cx = (b.x0 + b.x1) / 2 / width
        cy = (b.y0 + b.y1) / 2 / height
        lines.append(
            f"{class_index[b.label]} {cx:.6f} {cy:.6f} {(b.x1 - b.x0) / width:.6f} "
            f"{(b.y1 - b.y0) / height:.6f}\n"
        )
    return "".join(lines)


def data_yaml_text(splits: Sequence[str], classes: Sequence[str]) -> str:
    """The data.yaml Ultralytics reads (written by hand: the core does not depend on PyYAML).

    It has no ``path`` key: Ultralytics then takes the YAML file's own folder as the data set root,
    so the set trains wherever it is moved or unpacked. (A relative ``path``, even ".", is resolved
    against the working directory instead, and an absolute one breaks when the folder moves.)
    """
    lines = []
    for s in ("train", "val", "test"):
        if s in splits:
            lines.append(f"{s}: images/{s}")
    lines.append(f"nc: {len(classes)}")
    lines.append("names:")
    lines.extend(f"  {i}: {_yaml_str(name)}" for i, name in enumerate(classes))
    return "\n".join(lines) + "\n"


def _yaml_str(value: str) -> str:
    if re.fullmatch(r"[A-Za-z0-9_./\-]+", value) and value not in {"true", "false", "null", "yes", "no"}:
        return value
    return "'" + value.replace("'", "''") + "'"


def _place_image(src: Path, dst: Path, link: bool) -> bool:
    """Hard-link src to dst (True) or copy it (False) when linking is off or impossible."""
    if link:
        try:
            os.link(src, dst)
            return True
        except OSError:
            pass
    shutil.copyfile(src, dst)
    return False


def _validate_items(items: Sequence[ExportItem], view: View) -> None:
    problems: list[Problem] = []
    for item in items:
        if item.image_path.suffix.lower() not in IMAGE_SUFFIXES:
            problems.append(
                Problem(
                    f"image type {item.image_path.suffix!r} is not one Ultralytics reads",
                    file=str(item.image_path),
                )
            )
        if not item.image_path.is_file():
            problems.append(Problem("image file not found", file=str(item.image_path)))
        if view == "fan":
            g = item.geometry
            if g is None:
                problems.append(Problem("a fan export needs the frame's sonar geometry", file=item.stem))
            elif g.shape != (item.height, item.width):
                problems.append(
                    Problem(
                        f"frame is {item.width}x{item.height} but its geometry is {g.n_beams}x{g.n_ranges}",
                        file=item.stem,
                    )
                )
        if len(problems) >= 20:
            break
    if problems:
        raise InputError(problems)


def plan_yolo_split(
    timestamps_s: Sequence[float],
    is_manual: Sequence[bool],
    *,
    split: Sequence[float] = (0.75, 0.25),
    seed: int = 0,
    group_gap_s: float = 2.0,
    test_manual: bool = False,
) -> tuple[list[str], int]:
    """The split of each frame ("train", "val" or "test") and the number of time groups."""
    split_names = ["train", "val", "test"][: len(split)]
    n = len(timestamps_s)
    assignment = [""] * n
    rest = list(range(n))
    if test_manual:
        if len(split) > 2:
            raise InputError("give two fractions (train, val) together with test_manual", field="split")
        if not any(is_manual):
            raise InputError(
                "test_manual is set but no selected frame has manual labels", field="test_manual"
            )
        rest = [i for i in range(n) if not is_manual[i]]
        for i in range(n):
            if is_manual[i]:
                assignment[i] = "test"
    result = split_by_time(
        [timestamps_s[i] for i in rest], split, split_names, seed=seed, group_gap_s=group_gap_s
    )
    for k, i in enumerate(rest):
        assignment[i] = result.assignment[k]
    used = set(assignment)
    if "train" not in used or "val" not in used:
        raise InputError(
            f"the split leaves {'train' if 'train' not in used else 'val'} empty "
            f"({len(rest)} frames in {result.n_groups} time groups); select more frames",
            field="split",
        )
    return assignment, result.n_groups


class YoloWriter:
    """Writes frames of a YOLO data set into ``root`` one at a time (also from separate processes)."""

    def __init__(
        self,
        root: Path,
        classes: Sequence[str],
        *,
        view: View = "polar",
        link: bool = True,
        px_per_m: float | None = None,
    ) -> None:
        self.root = Path(root)
        self.names = check_classes(classes)
        self.class_index = {name: i for i, name in enumerate(self.names)}
        if view not in ("polar", "fan"):
            raise InputError(f"view must be 'polar' or 'fan', got {view!r}", field="view")
        self.view = view
        self.link = link
        self.px_per_m = px_per_m
        self.report = ExportReport(
            out=self.root, n_items=0, n_boxes=0, boxes_per_class=dict.fromkeys(self.names, 0)
        )
        self._fan_sizes: dict[SonarGeometry, tuple[int, int]] = {}

    def make_dirs(self, splits: Sequence[str]) -> None:
        for s in splits:
            (self.root / "images" / s).mkdir(parents=True, exist_ok=True)
            (self.root / "labels" / s).mkdir(parents=True, exist_ok=True)

    def write(self, item: ExportItem, split: str) -> str:
        """Place the image and write the label file of one frame; returns the label text."""
        report = self.report
        if self.view == "polar":
            dst = self.root / "images" / split / f"{item.stem}{item.image_path.suffix.lower()}"
            dst.unlink(missing_ok=True)  # a resumed job may meet its own earlier file
            if _place_image(item.image_path, dst, self.link):
                report.linked += 1
            else:
                report.copied += 1
            width, height = item.width, item.height
            boxes = item.boxes
        else:
            g = item.geometry
            if g is None:
                raise InputError("a fan export needs the frame's sonar geometry", file=item.stem)
            image = cv2.imread(str(item.image_path), cv2.IMREAD_UNCHANGED)
            if image is None:
                raise InputError("image does not decode", file=str(item.image_path))
            fan = polar_to_fan(image, g, self.px_per_m)
            if g not in self._fan_sizes:
                layout = fan_layout(g, self.px_per_m)
                self._fan_sizes[g] = (layout.width_px, layout.height_px)
            width, height = self._fan_sizes[g]
            cv2.imwrite(str(self.root / "images" / split / f"{item.stem}.png"), fan)
            report.rendered += 1
            boxes = [Box(*polar_box_to_fan(b.xyxy, g, self.px_per_m), b.label, b.score) for b in item.boxes]
        kept = [
            clipped
            for _, clipped in exportable(
                boxes, self.names, width, height, stem=item.stem, dropped=report.dropped_boxes
            )
        ]
        for clipped in kept:
            report.boxes_per_class[clipped.label] += 1
        text = yolo_label_text(kept, width, height, self.class_index)
        (self.root / "labels" / split / f"{item.stem}.txt").write_text(text)
        report.n_boxes += len(kept)
        report.n_items += 1
        return text

    def write_data_yaml(self, splits: Sequence[str]) -> Path:
        used = [s for s in ("train", "val", "test") if s in splits]
        path = self.root / "data.yaml"
        path.write_text(data_yaml_text(used, self.names))
        return path


def export_yolo(
    items: Sequence[ExportItem],
    out_dir: Path,
    classes: Sequence[str],
    *,
    split: Sequence[float] = (0.75, 0.25),
    seed: int = 0,
    group_gap_s: float = 2.0,
    test_manual: bool = False,
    view: View = "polar",
    link: bool = True,
    px_per_m: float | None = None,
    progress: Progress | None = None,
) -> ExportReport:
    """Write an Ultralytics detection data set to ``out_dir`` (which must not exist yet).

    ``split`` gives the train and val fractions (a third value adds a random test split);
    ``test_manual`` instead puts every manually labelled frame into ``test`` and splits the rest.
    data.yaml holds no ``path``, so the set trains from wherever the folder is moved or unpacked.
    """
    t_start = time.perf_counter()
    names = check_classes(classes)
    if view not in ("polar", "fan"):
        raise InputError(f"view must be 'polar' or 'fan', got {view!r}", field="view")
    out_dir = Path(out_dir)
    if out_dir.exists() and any(out_dir.iterdir()):
        raise InputError("output folder exists and is not empty; choose a new folder", file=str(out_dir))
    items = list(items)
    if not items:
        raise InputError("nothing to export: no frames selected")
    check_unique_stems(items)
    _validate_items(items, view)
    assignment, n_groups = plan_yolo_split(
        [it.timestamp_s for it in items],
        [it.is_manual for it in items],
        split=split,
        seed=seed,
        group_gap_s=group_gap_s,
        test_manual=test_manual,
    )
    used = sorted(set(assignment), key=["train", "val", "test"].index)
    tmp = out_dir.with_name(out_dir.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    try:
        writer = YoloWriter(tmp, names, view=view, link=link, px_per_m=px_per_m)
        writer.make_dirs(used)
        digest = hashlib.sha256(f"seed={seed};split={list(split)};view={view};".encode())
        for n, (item, s) in enumerate(zip(items, assignment, strict=True)):
            text = writer.write(item, s)
            digest.update(f"{s}/{item.stem}\n{text}".encode())
            if progress is not None and (n % 256 == 0 or n == len(items) - 1):
                progress(n + 1, len(items))
        writer.write_data_yaml(used)
        out_dir.parent.mkdir(parents=True, exist_ok=True)
        if out_dir.exists():
            out_dir.rmdir()  # empty, checked above
        tmp.rename(out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    report = writer.report
    report.out = out_dir
    report.n_groups = n_groups
    report.splits = {s: assignment.count(s) for s in used}
    report.version = digest.hexdigest()[:16]
    report.files = [out_dir / "data.yaml"]
    report.elapsed_s = time.perf_counter() - t_start
    return report


# --- import -------------------------------------------------------------------------------


def read_names(folder: Path) -> list[str] | None:
    """Class names stored with a label folder: data.yaml ``names`` or a classes.txt, if any."""
    for candidate in (folder / "data.yaml", folder / "dataset.yaml", folder.parent / "data.yaml"):
        if candidate.is_file():
            names = _yaml_names(candidate.read_text(encoding="utf-8", errors="replace"))
            if names:
                return names
    for candidate in (folder / "classes.txt", folder.parent / "classes.txt"):
        if candidate.is_file():
            lines = candidate.read_text(encoding="utf-8").splitlines()
            return [line.strip() for line in lines if line.strip()]
    return None


def _yaml_names(text: str) -> list[str] | None:
    """``names`` of a data.yaml as a list (inline list, ``- name`` items or ``id: name`` mapping)."""
    lines = text.splitlines()
    for k, line in enumerate(lines):
        m = re.match(r"^names\s*:\s*(.*)$", line)
        if not m:
            continue
        inline = m.group(1).split("#", 1)[0].strip()
        if inline.startswith("["):
            return [_unquote(v) for v in inline.strip("[]").split(",") if v.strip()]
        if inline.startswith("{"):
            pairs = [p.split(":", 1) for p in inline.strip("{}").split(",") if ":" in p]
            return [_unquote(v) for _, v in sorted(pairs, key=lambda p: int(p[0]))]
        out: dict[int, str] = {}
        for sub in lines[k + 1 :]:
            if not sub.startswith((" ", "\t")) or not sub.strip():
                if sub.strip():
                    break
                continue
            item = sub.strip()
            if item.startswith("- "):
                out[len(out)] = _unquote(item[2:])
            elif ":" in item:
                key, value = item.split(":", 1)
                try:
                    out[int(key)] = _unquote(value)
                except ValueError:
                    break
        return [out[i] for i in sorted(out)] or None
    return None


def _unquote(value: str) -> str:
    v = value.split(" #", 1)[0].strip()
    if len(v) >= 2 and v[0] == v[-1] and v[0] in "'\"":
        v = v[1:-1].replace("''", "'") if v[0] == "'" else v[1:-1]
    return v


def import_yolo(
    folder: Path,
    frames: Mapping[str, tuple[int, int]],
    classes: Sequence[str],
    *,
    view: View = "polar",
    geometries: Mapping[str, SonarGeometry] | None = None,
    px_per_m: float | None = None,
    progress: Progress | None = None,
) -> ImportReport:
    """Read YOLO label files under ``folder`` (an export, a Label Studio YOLO export or a plain folder).

    Files are matched to frames by stem. Class ids are mapped through the folder's own names
    (data.yaml or classes.txt, which Label Studio sorts alphabetically) when it has them, else
    taken as indices into ``classes``. ``view="fan"`` maps boxes drawn on fan images back to polar.
    """
    names = check_classes(classes)
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError("not a folder of YOLO label files", file=str(folder))
    file_names = read_names(folder)
    report = ImportReport()
    if file_names is not None:
        missing = [n for n in file_names if n not in names]
        if missing:
            report.skipped_boxes.append(
                ("classes", f"classes {missing} are not in the survey ({names}); their boxes are skipped")
            )
    label_names = file_names if file_names is not None else names
    files = sorted(p for p in folder.rglob("*.txt") if p.name != "classes.txt")
    for n, path in enumerate(files):
        stem = path.stem
        rel = str(path.relative_to(folder))
        if stem not in frames:
            report.unmatched.append((rel, "no frame with this name in the survey"))
            continue
        if stem in report.boxes_by_stem:
            report.unmatched.append((rel, f"a second label file for frame {stem!r}; the first one is kept"))
            continue
        width, height = frames[stem]
        try:
            boxes = parse_yolo(path.read_text(encoding="utf-8"), width, height, label_names, file=rel)
        except InputError as exc:
            report.unmatched.append((rel, "; ".join(str(p) for p in exc.problems)))
            continue
        except UnicodeDecodeError:
            report.unmatched.append((rel, "not UTF-8 text"))
            continue
        kept: list[Box] = []
        for b in boxes:
            if b.label not in names:
                report.skipped_boxes.append((rel, f"class {b.label!r} is not in the survey"))
                continue
            if view == "fan":
                g = (geometries or {}).get(stem)
                if g is None:
                    report.unmatched.append((rel, "fan labels need the frame's sonar geometry"))
                    kept = []
                    break
                layout = fan_layout(g, px_per_m)
                b = parse_yolo_fan(path, b, width, height, layout.width_px, layout.height_px)
                b = Box(*fan_box_to_polar(b.xyxy, g, px_per_m), b.label, b.score)
            kept.append(b)
        else:
            report.boxes_by_stem[stem] = kept
            report.matched.append(stem)
        if progress is not None:
            progress(n + 1, len(files))
    return report


def parse_yolo_fan(path: Path, box: Box, width: int, height: int, fan_width: int, fan_height: int) -> Box:
    """Rescale a box parsed against the polar size to the fan image it was drawn on."""
    sx, sy = fan_width / width, fan_height / height
    return Box(box.x0 * sx, box.y0 * sy, box.x1 * sx, box.y1 * sy, box.label, box.score)


__all__ = [
    "IMAGE_SUFFIXES",
    "YoloWriter",
    "data_yaml_text",
    "export_yolo",
    "import_yolo",
    "plan_yolo_split",
    "read_names",
    "stem_of",
    "yolo_label_text",
]
