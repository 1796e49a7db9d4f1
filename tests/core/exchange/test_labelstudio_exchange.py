"""Label Studio export and import, checked against label-studio-sdk's own converters."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from xml.etree import ElementTree

import pytest
from exchange_helpers import CLASSES, assert_same_boxes, frames_of

from app.core.boxes import Box
from app.core.errors import InputError
from app.core.exchange import export_labelstudio, import_coco, import_labelstudio, import_yolo


def _items_with_auto_and_manual(items_factory, n: int = 10):
    items = items_factory(n, manual_every=2)
    for it in items:
        if it.is_manual:
            # the manual boxes corrected the automatic ones: shifted by a couple of pixels
            it.auto_boxes = [Box(b.x0 + 2, b.y0 + 1, b.x1 + 2, b.y1 + 1, b.label, b.score) for b in it.boxes]
            it.boxes = [Box(*b.xyxy, b.label) for b in it.boxes]
    return items


def test_tasks_follow_the_label_studio_format(tmp_path: Path, items_factory) -> None:
    items = _items_with_auto_and_manual(items_factory)
    items[0].optical_path = items[1].image_path
    export_labelstudio(items, tmp_path / "ls", CLASSES, model_version="knots-paper")
    tasks = json.loads((tmp_path / "ls" / "tasks.json").read_text())
    assert len(tasks) == len(items)
    assert tasks[0]["data"]["image"] == "/data/local-files/?d=images/sonar_0000.png"
    assert tasks[0]["data"]["optical"].endswith("optical/sonar_0000.png")
    region_ids = set()
    for task, item in zip(tasks, items, strict=True):
        auto = item.auto_boxes if item.is_manual else item.boxes
        if auto:
            (pred,) = task["predictions"]
            assert pred["model_version"] == "knots-paper"
            assert len(pred["result"]) == len(auto) and 0 < pred["score"] <= 1
        if item.is_manual:
            assert len(task["annotations"][0]["result"]) == len(item.boxes)
        else:
            assert "annotations" not in task
        for key in ("predictions", "annotations"):
            for r in (task.get(key) or [{"result": []}])[0]["result"]:
                assert (
                    r["type"] == "rectanglelabels" and r["from_name"] == "label" and r["to_name"] == "image"
                )
                assert (r["original_width"], r["original_height"]) == (64, 96)
                v = r["value"]
                assert v["rotation"] == 0 and v["rectanglelabels"][0] in CLASSES
                assert 0 <= v["x"] <= 100 and 0 < v["width"] <= 100
                region_ids.add(r["id"])
    first = tasks[0]["annotations"][0]["result"][0]["value"]
    b = items[0].boxes[0]
    assert first["x"] == pytest.approx(b.x0 / 64 * 100) and first["height"] == pytest.approx(
        b.height / 96 * 100
    )
    n_regions = sum(
        len(t.get(k, [{}])[0].get("result", []))
        for t in tasks
        for k in ("predictions", "annotations")
        if k in t
    )
    assert len(region_ids) == n_regions  # Label Studio needs unique result ids

    config = ElementTree.fromstring((tmp_path / "ls" / "config.xml").read_text())
    labels = config.find("RectangleLabels")
    assert labels.get("canRotate") == "false" and labels.get("toName") == "image"
    assert [(x.get("value"), x.get("category")) for x in labels] == [
        ("person", "0"),
        ("pot", "1"),
        ("pan", "2"),
    ]
    paired = ElementTree.fromstring((tmp_path / "ls" / "config_paired.xml").read_text())
    assert {i.get("value") for i in paired.iter("Image")} == {"$optical", "$image"}
    assert paired.find("RectangleLabels").get("toName") == "image"  # only the sonar frame is labelled


def test_round_trip_annotations_and_predictions(tmp_path: Path, items_factory) -> None:
    items = _items_with_auto_and_manual(items_factory)
    export_labelstudio(items, tmp_path / "ls", CLASSES)
    frames = frames_of(items)
    manual = import_labelstudio(tmp_path / "ls" / "tasks.json", frames, CLASSES)
    auto = import_labelstudio(tmp_path / "ls" / "tasks.json", frames, CLASSES, source="predictions")
    for item in items:
        if item.is_manual:
            assert_same_boxes(item.boxes, manual.boxes_by_stem[item.stem], tol_px=1e-6)
        expected_auto = item.auto_boxes if item.is_manual else item.boxes
        if expected_auto:
            got = auto.boxes_by_stem[item.stem]
            assert_same_boxes(expected_auto, got, tol_px=1e-6)
            assert sorted(g.score for g in got) == sorted(b.score for b in expected_auto)
    assert dict(manual.unmatched) == {
        it.stem: "the task has no annotations" for it in items if not it.is_manual
    }


def _as_label_studio_export(tasks_json: Path, out: Path) -> Path:
    """What Label Studio gives back after importing our tasks: ids and annotation metadata added."""
    tasks = json.loads(tasks_json.read_text())
    for i, task in enumerate(tasks, start=1):
        task["id"] = i
        for a in task.get("annotations", []):
            a.update(id=1000 + i, created_at="2026-01-01T00:00:00Z", completed_by=1)
    out.write_text(json.dumps(tasks))
    return out


def test_label_studio_sdk_converter_gives_the_same_boxes(tmp_path: Path, items_factory) -> None:
    converter_mod = pytest.importorskip("label_studio_sdk.converter")
    items = _items_with_auto_and_manual(items_factory, 12)
    export_labelstudio(items, tmp_path / "ls", CLASSES)
    exported = _as_label_studio_export(tmp_path / "ls" / "tasks.json", tmp_path / "export.json")
    converter = converter_mod.Converter(
        config=(tmp_path / "ls" / "config.xml").read_text(), project_dir=None, download_resources=False
    )
    converter.convert(str(exported), str(tmp_path / "sdk_yolo"), "YOLO", is_dir=False)
    converter.convert(str(exported), str(tmp_path / "sdk_coco"), "COCO", is_dir=False)
    # the category attributes keep the survey's class order in Label Studio's own YOLO export
    assert (tmp_path / "sdk_yolo" / "classes.txt").read_text().split() == CLASSES
    frames = frames_of(items)
    via_yolo = import_yolo(tmp_path / "sdk_yolo", frames, CLASSES)
    via_coco = import_coco(tmp_path / "sdk_coco" / "result.json", frames, CLASSES)
    manual = [it for it in items if it.is_manual and it.boxes]
    assert manual
    for item in manual:
        assert_same_boxes(item.boxes, via_yolo.boxes_by_stem[item.stem], tol_px=1e-3)
        assert_same_boxes(item.boxes, via_coco.boxes_by_stem[item.stem], tol_px=1e-3)


def test_zip_with_bundled_images(tmp_path: Path, items_factory) -> None:
    items = items_factory(5)
    report = export_labelstudio(
        items,
        tmp_path / "ls.zip",
        CLASSES,
        bundle_images=True,
        image_url=lambda it: f"http://127.0.0.1:8000/api/img/{it.stem}",
    )
    with zipfile.ZipFile(report.out) as zf:
        names = set(zf.namelist())
        assert {"tasks.json", "config.xml", "config_paired.xml"} <= names
        assert {f"images/{it.stem}.png" for it in items} <= names
        assert zf.read("images/sonar_0001.png") == items[1].image_path.read_bytes()
    got = import_labelstudio(tmp_path / "ls.zip", frames_of(items), CLASSES, source="predictions")
    assert sorted(got.matched) == sorted(it.stem for it in items if it.boxes)  # matched by data.stem
    assert not list(tmp_path.glob("*.partial"))


def test_import_of_a_real_export_shape(tmp_path: Path) -> None:
    def region(rid, x, label, rotation=0):
        return {
            "id": rid,
            "type": "rectanglelabels",
            "from_name": "label",
            "to_name": "image",
            "original_width": 200,
            "original_height": 100,
            "value": {
                "x": x,
                "y": 10,
                "width": 10,
                "height": 20,
                "rotation": rotation,
                "rectanglelabels": [label],
            },
        }

    tasks = [
        {
            "id": 1,
            "data": {"image": "/data/upload/3/8f3a2b1c-sonar_0001.png"},
            "annotations": [
                {"id": 1, "created_at": "2026-01-01T10:00:00Z", "result": [region("a", 0, "pot")]},
                {
                    "id": 2,
                    "created_at": "2026-01-02T10:00:00Z",
                    "result": [region("b", 50, "pan"), region("c", 10, "seal"), region("d", 20, "pot", 30)],
                },
                {"id": 3, "created_at": "2026-01-03T10:00:00Z", "was_cancelled": True, "result": []},
            ],
        },
        {"id": 2, "data": {"image": "https://example.com/x/unknown.png"}, "annotations": []},
    ]
    path = tmp_path / "project-3.json"
    path.write_text(json.dumps(tasks))
    report = import_labelstudio(path, {"sonar_0001": (200, 100)}, CLASSES)
    assert report.boxes_by_stem == {"sonar_0001": [Box(100, 10, 120, 30, "pan")]}  # latest kept annotation
    reasons = " ".join(r for _, r in report.skipped_boxes)
    assert "seal" in reasons and "rotated" in reasons
    assert report.unmatched == [
        ("https://example.com/x/unknown.png", "no frame with this image name in the survey")
    ]


def test_malformed_json_names_the_file_and_line(tmp_path: Path) -> None:
    path = tmp_path / "broken.json"
    path.write_text('[\n{"data": {"image": "a.png"}},\n{oops}\n]')
    with pytest.raises(InputError) as exc:
        import_labelstudio(path, {"a": (10, 10)}, CLASSES)
    assert exc.value.problems[0].file == "broken.json" and exc.value.problems[0].line == 3
