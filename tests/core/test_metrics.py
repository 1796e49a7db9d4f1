"""Matching, the paper's Table I and detection metrics against pycocotools."""

from __future__ import annotations

import contextlib
import io
import math

import numpy as np
import pytest

from app.core.boxes import Box
from app.core.metrics import (
    FrameBoxes,
    detection_metrics,
    iou_table,
    iou_values,
    match_boxes,
    match_frames,
)

CLASSES = ["person", "pot", "pan"]


def test_match_is_one_to_one_and_best_iou_first() -> None:
    ref = [Box(0, 0, 10, 10, "pot"), Box(4, 0, 14, 10, "pot")]
    # auto 0 overlaps both references; it must go to the better one (ref 1), leaving ref 0 to auto 1
    auto = [Box(4, 0, 14, 10, "pot"), Box(0, 0, 9, 10, "pot")]
    matches = {(m.auto_index, m.ref_index): m.iou for m in match_boxes(auto, ref)}
    assert matches[(0, 1)] == pytest.approx(1.0)
    assert matches[(1, 0)] == pytest.approx(0.9)
    assert len(matches) == 2


def test_classes_never_match_each_other() -> None:
    matches = match_boxes([Box(0, 0, 10, 10, "pan")], [Box(0, 0, 10, 10, "pot")])
    assert {(m.auto_index, m.ref_index, m.label) for m in matches} == {(None, 0, "pot"), (0, None, "pan")}


def test_table_one_on_hand_computed_frames() -> None:
    frames = [
        # frame 0: a perfect person, a pot at IOU 0.5 exactly (not > 0.5), an extra pan
        (
            [Box(0, 0, 10, 10, "person"), Box(20, 0, 30, 10, "pot"), Box(50, 50, 60, 60, "pan")],
            [Box(0, 0, 10, 10, "person"), Box(20, 0, 40, 10, "pot")],
        ),
        # frame 1: the person is missed (the auto box does not overlap), a pan at IOU 0.25
        (
            [Box(100, 100, 110, 110, "person"), Box(0, 0, 10, 10, "pan")],
            [Box(0, 50, 10, 60, "person"), Box(0, 0, 10, 2.5, "pan")],
        ),
    ]
    table = iou_table(frames, CLASSES)
    person, pot, pan, all_ = table["person"], table["pot"], table["pan"], table["all"]
    assert (person["n"], person["n_overlap"], person["n_iou_gt_05"]) == (2, 1, 1)
    assert person["mean_iou"] == pytest.approx(0.5)
    assert person["mean_iou_se"] == pytest.approx(0.5 / math.sqrt(2))  # sigma of [1, 0] is 0.5
    assert person["mean_iou_overlap"] == pytest.approx(1.0)
    assert (person["misses"], person["false_positives"]) == (1, 1)
    assert (pot["n"], pot["n_overlap"], pot["n_iou_gt_05"], pot["mean_iou"]) == (1, 1, 0, pytest.approx(0.5))
    assert (pan["n"], pan["misses"], pan["false_positives"]) == (1, 0, 1)
    assert pan["mean_iou"] == pytest.approx(0.25)
    assert all_["n"] == 4 and all_["n_overlap"] == 3 and all_["n_iou_gt_05"] == 1
    vals = np.array([1.0, 0.0, 0.5, 0.25])
    assert all_["mean_iou"] == pytest.approx(vals.mean())
    assert all_["mean_iou_se"] == pytest.approx(vals.std() / 2)
    assert all_["mean_iou_overlap"] == pytest.approx(np.mean([1.0, 0.5, 0.25]))
    assert all_["mean_iou_overlap_se"] == pytest.approx(np.std([1.0, 0.5, 0.25]) / math.sqrt(3))
    assert (all_["misses"], all_["false_positives"]) == (1, 2)


def test_empty_input_gives_zero_rows() -> None:
    table = iou_table([], CLASSES)
    assert table["all"]["n"] == 0 and table["all"]["mean_iou"] == 0.0


def test_iou_values_keep_the_reference_box_for_binning() -> None:
    ref = Box(0, 100, 10, 120, "pot")
    values, extras = iou_values([([Box(0, 100, 10, 110, "pot"), Box(50, 0, 60, 5, "pot")], [ref])])
    assert len(values) == 1 and values[0].ref == ref and values[0].iou == pytest.approx(0.5)
    assert len(extras) == 1 and extras[0].auto == Box(50, 0, 60, 5, "pot")


def _tied_boxes(rng: np.random.Generator, n: int) -> list[Box]:
    """Boxes on a small integer grid: many equal IOUs, equal boxes, empty boxes and three classes."""
    out = []
    for _ in range(n):
        x0, y0 = int(rng.integers(0, 6)), int(rng.integers(0, 6))
        w, h = int(rng.integers(0, 5)), int(rng.integers(1, 5))
        out.append(Box(x0, y0, x0 + w, y0 + h, str(rng.choice(["pot", "pan", "person"]))))
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matching_all_frames_at_once_equals_matching_each_frame(seed: int) -> None:
    """The dashboard matches every frame in one vectorised pass; it must pair the same boxes, with the
    same IOU bit for bit and in the same order, as match_boxes frame by frame (ties included)."""
    rng = np.random.default_rng(seed)
    frames = [(_tied_boxes(rng, int(rng.integers(0, 7))), _tied_boxes(rng, int(rng.integers(0, 7))))
              for _ in range(400)]
    want_values, want_extras = [], []
    for f, (auto, ref) in enumerate(frames):
        for m in match_boxes(auto, ref):
            if m.ref_index is None:
                want_extras.append((f, m.auto_index))
            else:
                want_values.append((f, m.ref_index, m.auto_index, m.iou))
    auto_boxes = FrameBoxes.from_lists([a for a, _ in frames])
    ref_boxes = FrameBoxes.from_lists([r for _, r in frames])
    first_auto = np.searchsorted(auto_boxes.frame, np.arange(len(frames)))
    first_ref = np.searchsorted(ref_boxes.frame, np.arange(len(frames)))
    m = match_frames(auto_boxes, ref_boxes)
    got_values = [
        (int(ref_boxes.frame[r]), int(r - first_ref[ref_boxes.frame[r]]),
         None if a < 0 else int(a - first_auto[auto_boxes.frame[a]]), i)
        for r, a, i in zip(m.ref.tolist(), m.auto.tolist(), m.iou.tolist(), strict=True)
    ]
    got_extras = [
        (int(auto_boxes.frame[a]), int(a - first_auto[auto_boxes.frame[a]])) for a in m.false_positives
    ]
    assert sum(1 for v in want_values if v[2] is not None) > 100  # the case has many matches and ties
    assert got_values == want_values
    assert got_extras == want_extras
    values, extras = iou_values(frames)
    assert [(v.frame, v.iou) for v in values] == [(v[0], v[3]) for v in want_values]
    assert len(extras) == len(want_extras)


def test_matching_no_frames_or_one_side_empty() -> None:
    empty = FrameBoxes.from_lists([[], []])
    some = FrameBoxes.from_lists([[Box(0, 0, 1, 1, "pot")], []])
    assert match_frames(empty, empty).iou.size == 0
    only_auto = match_frames(some, empty)
    assert only_auto.ref.size == 0 and only_auto.false_positives.tolist() == [0]
    only_ref = match_frames(empty, some)
    assert only_ref.auto.tolist() == [-1] and only_ref.iou.tolist() == [0.0]


def test_detection_metrics_perfect_and_empty() -> None:
    refs = [[Box(0, 0, 10, 10, "pot"), Box(20, 20, 40, 40, "person")], [Box(5, 5, 15, 15, "pot")]]
    preds = [[Box(*b.xyxy, b.label, 0.9) for b in frame] for frame in refs]
    m = detection_metrics(preds, refs, CLASSES)
    assert m["pot"]["instances"] == 2 and m["pot"]["images"] == 2
    assert m["all"]["map50"] == pytest.approx(0.995)  # 101-point trapezoid of a step at recall 1
    assert m["all"]["precision"] == pytest.approx(1.0) and m["all"]["recall"] == pytest.approx(1.0)
    assert m["pan"]["instances"] == 0 and m["pan"]["map50"] == 0.0
    none = detection_metrics([[], []], refs, CLASSES)
    assert none["all"]["map50"] == 0.0 and none["all"]["recall"] == 0.0


def _random_case(rng: np.random.Generator, n_images: int) -> tuple[list[list[Box]], list[list[Box]]]:
    refs: list[list[Box]] = []
    preds: list[list[Box]] = []
    for _ in range(n_images):
        frame_refs: list[Box] = []
        frame_preds: list[Box] = []
        for _ in range(rng.integers(0, 5)):
            x, y = rng.uniform(0, 400, 2)
            w, h = rng.uniform(10, 80, 2)
            label = CLASSES[int(rng.integers(0, 3))]
            frame_refs.append(Box(x, y, x + w, y + h, label))
            if rng.random() < 0.85:  # detected, with localisation error and sometimes the wrong class
                j = rng.normal(0, 0.15, 4) * np.array([w, h, w, h])
                wrong = rng.random() < 0.1
                frame_preds.append(
                    Box(
                        x + j[0],
                        y + j[1],
                        x + w + j[2],
                        y + h + j[3],
                        CLASSES[(CLASSES.index(label) + 1) % 3] if wrong else label,
                        float(rng.uniform(0.05, 1.0)),
                    )
                )
        for _ in range(rng.integers(0, 3)):  # false positives, usually at lower confidence
            x, y = rng.uniform(0, 400, 2)
            w, h = rng.uniform(10, 80, 2)
            frame_preds.append(
                Box(x, y, x + w, y + h, CLASSES[int(rng.integers(0, 3))], float(rng.uniform(0.0, 0.7)))
            )
        refs.append(frame_refs)
        preds.append(frame_preds)
    return preds, refs


def _coco_map50(preds: list[list[Box]], refs: list[list[Box]]) -> float:
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    cat = {name: i + 1 for i, name in enumerate(CLASSES)}
    gt = {
        "images": [
            {"id": i + 1, "width": 500, "height": 500, "file_name": f"{i}.png"} for i in range(len(refs))
        ],
        "categories": [{"id": v, "name": k} for k, v in cat.items()],
        "annotations": [],
    }
    dets = []
    for i, (frame_preds, frame_refs) in enumerate(zip(preds, refs, strict=True)):
        for b in frame_refs:
            gt["annotations"].append(
                {
                    "id": len(gt["annotations"]) + 1,
                    "image_id": i + 1,
                    "category_id": cat[b.label],
                    "bbox": [b.x0, b.y0, b.width, b.height],
                    "area": b.area,
                    "iscrowd": 0,
                }
            )
        for b in frame_preds:
            dets.append(
                {
                    "image_id": i + 1,
                    "category_id": cat[b.label],
                    "bbox": [b.x0, b.y0, b.width, b.height],
                    "score": b.score,
                }
            )
    with contextlib.redirect_stdout(io.StringIO()):
        coco = COCO()
        coco.dataset = gt
        coco.createIndex()
        ev = COCOeval(coco, coco.loadRes(dets), "bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return float(ev.stats[1])  # AP at IoU=.50, area all, maxDets 100


@pytest.mark.parametrize("seed", range(6))
def test_map50_agrees_with_pycocotools(seed: int) -> None:
    pytest.importorskip("pycocotools")
    rng = np.random.default_rng(seed)
    preds, refs = _random_case(rng, 60)
    ours = detection_metrics(preds, refs, CLASSES)["all"]["map50"]
    coco = _coco_map50(preds, refs)
    # Same matching threshold (IoU >= 0.5), one-to-one, mean over classes with labels. They
    # differ in small ways: COCO samples the precision envelope as a step at 101 recall points
    # and matches each image's detections in confidence order, Ultralytics integrates the
    # linearly interpolated envelope (trapezoid) and matches by best IOU. On ~100 boxes per
    # class this moves AP by well under 0.01 (0.004 at most over seeds 0-9).
    assert abs(ours - coco) < 0.01, (ours, coco)
    assert 0.3 < coco < 0.99  # the data set is neither trivial nor hopeless
