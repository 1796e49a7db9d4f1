"""Ultralytics YOLO export: layout, split, links, fan view, and the import round trip."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import pytest
import yaml
from exchange_helpers import CLASSES, assert_same_boxes, frames_of, make_items

from app.core.boxes import Box
from app.core.errors import InputError
from app.core.exchange import export_yolo, import_yolo
from app.core.geometry import fan_layout, polar_box_to_fan


def _label_files(root: Path) -> dict[str, Path]:
    return {p.stem: p for p in (root / "labels").rglob("*.txt")}


def test_polar_export_is_trainable_layout(tmp_path: Path, items_factory) -> None:
    items = items_factory(40)
    out = tmp_path / "ds"
    report = export_yolo(items, out, CLASSES, seed=3)
    data = yaml.safe_load((out / "data.yaml").read_text())
    assert data["names"] == {0: "person", 1: "pot", 2: "pan"}  # survey order, not alphabetical
    assert "path" not in data  # Ultralytics then resolves train/val against the yaml's own folder
    assert data["train"] == "images/train" and data["val"] == "images/val"
    assert "test" not in data
    assert report.splits["train"] + report.splits["val"] == 40 and report.splits["val"] >= 1
    assert 0.6 <= report.splits["train"] / 40 <= 0.9
    for split in ("train", "val"):
        images = sorted(p.stem for p in (out / "images" / split).iterdir())
        labels = sorted(p.stem for p in (out / "labels" / split).iterdir())
        assert images == labels and images
    for item in items:
        image = next((out / "images").rglob(item.image_path.name))
        assert os.path.samefile(image, item.image_path)  # hard link: nothing re-encoded or copied
        for line in _label_files(out)[item.stem].read_text().splitlines():
            fields = line.split()
            assert len(fields) == 5 and 0 <= int(fields[0]) < 3
            assert all(0.0 <= float(v) <= 1.0 for v in fields[1:])
    assert report.linked == 40 and report.copied == 0
    assert not list(tmp_path.glob("*.partial"))


def test_copy_when_linking_is_off(tmp_path: Path, items_factory) -> None:
    items = items_factory(8)
    report = export_yolo(items, tmp_path / "ds", CLASSES, link=False)
    assert report.copied == 8
    copied = next((tmp_path / "ds" / "images").rglob(items[0].image_path.name))
    assert not os.path.samefile(copied, items[0].image_path)
    assert copied.read_bytes() == items[0].image_path.read_bytes()


def test_round_trip_gives_the_same_boxes(tmp_path: Path, items_factory) -> None:
    items = items_factory(30)
    export_yolo(items, tmp_path / "ds", CLASSES)
    report = import_yolo(tmp_path / "ds", frames_of(items), CLASSES)
    assert sorted(report.matched) == sorted(it.stem for it in items) and not report.unmatched
    for item in items:
        assert_same_boxes(item.boxes, report.boxes_by_stem[item.stem], tol_px=0.01)


def test_split_keeps_time_groups_together_and_is_seeded(tmp_path: Path) -> None:
    # ten bursts of six frames 0.1 s apart, bursts 10 s apart: each burst must stay on one side
    items = []
    for burst in range(10):
        part = make_items(tmp_path / f"b{burst}", 6, seed=burst)
        for k, it in enumerate(part):
            it.stem = f"b{burst}_{k}"
            it.timestamp_s = burst * 10.0 + k * 0.1
        items += part
    split_of = {}
    for seed in (0, 0, 1):
        out = tmp_path / f"ds{len(split_of)}"
        report = export_yolo(items, out, CLASSES, seed=seed)
        assert report.n_groups == 10
        split_of[len(split_of)] = {p.stem: p.parent.name for p in (out / "labels").rglob("*.txt")}
    assert split_of[0] == split_of[1]  # same seed, same split
    assert split_of[0] != split_of[2]  # another seed, another split
    for assignment in split_of.values():
        for burst in range(10):
            assert len({assignment[f"b{burst}_{k}"] for k in range(6)}) == 1
        assert sum(1 for v in assignment.values() if v == "val") in (12, 18)  # 2 or 3 bursts of 10


def test_manual_frames_become_the_test_set(tmp_path: Path, items_factory) -> None:
    items = items_factory(30, manual_every=4)
    out = tmp_path / "ds"
    report = export_yolo(items, out, CLASSES, test_manual=True)
    test_stems = {p.stem for p in (out / "labels" / "test").iterdir()}
    assert test_stems == {it.stem for it in items if it.is_manual}
    assert yaml.safe_load((out / "data.yaml").read_text())["test"] == "images/test"
    assert report.splits["test"] == len(test_stems)


def test_fan_export_renders_images_and_maps_boxes(tmp_path: Path, items_factory) -> None:
    items = items_factory(6)
    out = tmp_path / "fan"
    report = export_yolo(items, out, CLASSES, view="fan")
    assert report.rendered == 6 and report.linked == 0
    layout = fan_layout(items[0].geometry)
    item = next(it for it in items if it.boxes)
    image = cv2.imread(str(next((out / "images").rglob(f"{item.stem}.png"))), cv2.IMREAD_UNCHANGED)
    assert image.shape == (layout.height_px, layout.width_px)
    fan_frames = {it.stem: (layout.width_px, layout.height_px) for it in items}
    got = import_yolo(out, fan_frames, CLASSES).boxes_by_stem[item.stem]
    expected = []
    for b in item.boxes:
        u0, v0, u1, v1 = polar_box_to_fan(b.xyxy, item.geometry)
        expected.append(
            Box(max(u0, 0), max(v0, 0), min(u1, layout.width_px), min(v1, layout.height_px), b.label)
        )
    assert_same_boxes(expected, got, tol_px=0.01)
    # and back to polar: the fan rectangle covers the original polar box
    back = import_yolo(
        out, frames_of(items), CLASSES, view="fan", geometries={it.stem: it.geometry for it in items}
    ).boxes_by_stem[item.stem]
    for b in item.boxes:
        assert any(
            c.label == b.label
            and c.x0 <= b.x0 + 1
            and c.y0 <= b.y0 + 1
            and c.x1 >= b.x1 - 1
            and c.y1 >= b.y1 - 1
            for c in back
        )


def test_bad_input_leaves_nothing_behind(tmp_path: Path, items_factory) -> None:
    items = items_factory(6)
    items[3].image_path.unlink()
    with pytest.raises(InputError, match="image file not found"):
        export_yolo(items, tmp_path / "ds", CLASSES)
    assert not (tmp_path / "ds").exists() and not list(tmp_path.glob("*.partial"))
    items = items_factory(6)
    items[2].image_path.write_bytes(b"not a png")
    with pytest.raises(InputError, match="does not decode"):
        export_yolo(items, tmp_path / "fan", CLASSES, view="fan")
    assert not (tmp_path / "fan").exists() and not list(tmp_path.glob("*.partial"))
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("")
    with pytest.raises(InputError, match="not empty"):
        export_yolo(items_factory(6), tmp_path / "full", CLASSES)


def test_unknown_classes_and_outside_boxes_are_reported(tmp_path: Path, items_factory) -> None:
    items = items_factory(8)
    items[0].boxes = [Box(0, 0, 5, 5, "seal"), Box(100, 100, 120, 120, "pot"), Box(-3, 2, 4, 8, "pot")]
    report = export_yolo(items, tmp_path / "ds", CLASSES)
    reasons = [r for stem, r in report.dropped_boxes if stem == items[0].stem]
    assert len(reasons) == 2 and "seal" in reasons[0] and "outside" in reasons[1]
    got = import_yolo(tmp_path / "ds", frames_of(items), CLASSES).boxes_by_stem[items[0].stem]
    assert_same_boxes([Box(0, 2, 4, 8, "pot")], got, tol_px=0.01)  # clipped to the image


def test_import_maps_ids_through_the_folders_own_names(tmp_path: Path) -> None:
    # Label Studio's YOLO export: classes.txt in alphabetical order, labels/<stem>.txt
    folder = tmp_path / "ls_yolo"
    (folder / "labels").mkdir(parents=True)
    (folder / "classes.txt").write_text("pan\nperson\npot\n")
    (folder / "labels" / "sonar_0001.txt").write_text("2 0.5 0.5 0.25 0.5\n0 0.1 0.1 0.1 0.1\n")
    (folder / "labels" / "stranger.txt").write_text("0 0.5 0.5 0.1 0.1\n")
    (folder / "labels" / "sonar_0002.txt").write_text("7 0.5 0.5 0.1 0.1\n")
    frames = {"sonar_0001": (100, 200), "sonar_0002": (100, 200)}
    report = import_yolo(folder, frames, CLASSES)
    assert_same_boxes(
        [Box(37.5, 50, 62.5, 150, "pot"), Box(5, 10, 15, 30, "pan")],
        report.boxes_by_stem["sonar_0001"],
        tol_px=1e-6,
    )
    reasons = dict(report.unmatched)
    assert "no frame" in reasons["labels/stranger.txt"]
    bad = reasons["labels/sonar_0002.txt"]
    assert "unknown class id 7" in bad and ":1" in bad  # names the line
