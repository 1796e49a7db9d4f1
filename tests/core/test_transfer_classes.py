"""The engine knows nothing of class names: what it knows of a class comes from the survey."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from app.core.bundle import load_bundle
from app.core.metrics import iou_table
from app.core.params import preset
from app.core.transfer import classes_without_size, label_bundle

SIZES_M = {"person": 1.7, "pot": 0.4, "pan": 0.5}


def _survey_copy(source: Path, target: Path, names: dict[str, str], sizes_m: dict[str, float]) -> Path:
    shutil.copytree(source, target)
    survey = json.loads((target / "survey.json").read_text())
    survey["classes"] = [names.get(c, c) for c in survey["classes"]]
    survey["class_sizes_m"] = sizes_m
    (target / "survey.json").write_text(json.dumps(survey))
    return target


def _mean_iou(root: Path) -> tuple[float, list[list[tuple[float, ...]]]]:
    bundle = load_bundle(root)
    frames, boxes = [], []
    for result in label_bundle(bundle, preset("default")):
        truth = bundle.truth_sonar_boxes(bundle.sonar_frames[result.sonar_index]) or []
        frames.append(([d.box for d in result.boxes], truth))
        boxes.append([d.box.xyxy for d in result.boxes])
    return float(iou_table(frames, bundle.classes)["all"]["mean_iou"]), boxes


def test_renaming_every_class_changes_nothing(sim_bundle: Path, tmp_path: Path) -> None:
    names = {"person": "diver", "pot": "Bottle", "pan": "Tire"}
    original = _survey_copy(sim_bundle, tmp_path / "a", {}, SIZES_M)
    renamed = _survey_copy(sim_bundle, tmp_path / "b", names, {names[k]: v for k, v in SIZES_M.items()})
    iou_a, boxes_a = _mean_iou(original)
    iou_b, boxes_b = _mean_iou(renamed)
    assert abs(iou_a - iou_b) < 0.01
    assert boxes_a == boxes_b and any(boxes_a)


def test_the_survey_sizes_are_what_the_engine_reads(sim_bundle: Path, tmp_path: Path) -> None:
    sized = load_bundle(_survey_copy(sim_bundle, tmp_path / "a", {}, SIZES_M))
    unsized = load_bundle(_survey_copy(sim_bundle, tmp_path / "b", {}, {}))
    assert classes_without_size(sized, preset("default")) == []
    assert classes_without_size(unsized, preset("default")) == unsized.classes
    with_sizes = [[d.box for d in r.boxes] for r in label_bundle(sized, preset("default"))]
    without = [[d.box for d in r.boxes] for r in label_bundle(unsized, preset("default"))]
    assert with_sizes != without  # the range prior follows the survey's sizes
