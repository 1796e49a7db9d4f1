"""COCO export: round trip, stable category ids, and pycocotools agreeing with our mAP50."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest
from exchange_helpers import CLASSES, assert_same_boxes, frames_of

from app.core.boxes import Box
from app.core.errors import InputError
from app.core.exchange import export_coco, import_coco
from app.core.metrics import detection_metrics


def test_round_trip_and_stable_ids(tmp_path: Path, items_factory) -> None:
    items = items_factory(15)
    report = export_coco(items, tmp_path / "coco.json", CLASSES)
    doc = json.loads((tmp_path / "coco.json").read_text())
    assert doc["categories"] == [
        {"id": 1, "name": "person", "supercategory": "object"},
        {"id": 2, "name": "pot", "supercategory": "object"},
        {"id": 3, "name": "pan", "supercategory": "object"},
    ]
    assert [im["file_name"] for im in doc["images"]] == [f"{it.stem}.png" for it in items]
    ann = doc["annotations"][0]
    first = next(b for it in items for b in it.boxes)
    assert ann["bbox"] == [first.x0, first.y0, first.width, first.height] and ann["area"] == first.area
    assert report.n_boxes == sum(len(it.boxes) for it in items)
    got = import_coco(tmp_path / "coco.json", frames_of(items), CLASSES)
    assert sorted(got.matched) == sorted(it.stem for it in items)
    for item in items:
        assert_same_boxes(item.boxes, got.boxes_by_stem[item.stem], tol_px=1e-9)


def test_pycocotools_on_the_export_matches_detection_metrics(tmp_path: Path, items_factory) -> None:
    pytest.importorskip("pycocotools")
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    rng = np.random.default_rng(7)
    items = items_factory(80, seed=11)
    predictions: dict[str, list[Box]] = {}
    for it in items:
        preds = []
        for b in it.boxes:
            if rng.random() < 0.8:
                j = rng.normal(0, 0.12, 4) * np.array([b.width, b.height, b.width, b.height])
                preds.append(
                    Box(
                        b.x0 + j[0],
                        b.y0 + j[1],
                        b.x1 + j[2],
                        b.y1 + j[3],
                        b.label,
                        float(rng.uniform(0.1, 1)),
                    )
                )
        if rng.random() < 0.4:
            x, y = rng.uniform(0, 50), rng.uniform(0, 80)
            preds.append(
                Box(x, y, x + 8, y + 10, CLASSES[int(rng.integers(0, 3))], float(rng.uniform(0, 0.6)))
            )
        predictions[it.stem] = preds
    report = export_coco(items, tmp_path / "gt.json", CLASSES, predictions=predictions)
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO(str(report.files[0]))
        ev = COCOeval(gt, gt.loadRes(str(report.files[1])), "bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    ours = detection_metrics([predictions[it.stem] for it in items], [it.boxes for it in items], CLASSES)
    # Interpolation differs slightly (COCO: 101-point step sampling; ours and Ultralytics:
    # trapezoid over the interpolated envelope); matching is the same at IoU >= 0.5.
    assert ours["all"]["map50"] == pytest.approx(ev.stats[1], abs=0.01)
    assert 0.3 < ev.stats[1] < 0.99


def test_foreign_ids_and_bad_files(tmp_path: Path) -> None:
    doc = {
        "images": [
            {"id": 7, "file_name": "a/b/sonar_0001.jpg", "width": 200, "height": 100},
            {"id": 8, "file_name": "nowhere.jpg"},
        ],
        "categories": [{"id": 0, "name": "pan"}, {"id": 5, "name": "rock"}],
        "annotations": [
            {"id": 1, "image_id": 7, "category_id": 0, "bbox": [10, 10, 20, 20]},
            {"id": 2, "image_id": 7, "category_id": 5, "bbox": [0, 0, 5, 5]},
        ],
    }
    path = tmp_path / "other.json"
    path.write_text(json.dumps(doc))
    # the survey stores this frame at half the size the COCO file declares: boxes are rescaled
    got = import_coco(path, {"sonar_0001": (100, 50)}, CLASSES)
    assert got.boxes_by_stem == {"sonar_0001": [Box(5, 5, 15, 15, "pan")]}
    assert "rock" in got.skipped_boxes[0][1] and got.unmatched[0][0] == "nowhere.jpg"
    path.write_text('{"images": 3}')
    with pytest.raises(InputError, match="images"):
        import_coco(path, {}, CLASSES)
    path.write_text("{")
    with pytest.raises(InputError, match="malformed JSON"):
        import_coco(path, {}, CLASSES)
