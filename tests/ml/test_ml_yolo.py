"""Ultralytics training, model validation and prediction on tiny synthetic data, offline."""

from __future__ import annotations

from pathlib import Path

import cv2
import pytest
from yolo_helpers import CLASSES, no_network

from app.core.errors import InputError
from app.core.metrics import detection_metrics

pytest.importorskip("ultralytics")


def test_exported_data_yaml_passes_ultralytics_checks(tiny_dataset) -> None:
    from app.ml.yolo import ensure_offline

    ensure_offline()
    from ultralytics.data.utils import check_det_dataset

    data_yaml, items = tiny_dataset
    with no_network():
        data = check_det_dataset(str(data_yaml))
    assert data["names"] == dict(enumerate(CLASSES)) and data["nc"] == 3
    assert Path(data["train"]).is_dir() and Path(data["val"]).is_dir()


@pytest.mark.slow
def test_one_epoch_trains_and_the_weights_load(tiny_model, tiny_dataset) -> None:
    from app.ml.yolo import load_detector

    result, seen = tiny_model
    assert result.best_weights.is_file() and result.epochs_run == 1 and not result.cancelled
    assert len(seen) == 1 and seen[0]["epoch"] == 1 and seen[0]["epochs"] == 1
    assert {"train_box_loss", "train_cls_loss"} <= set(seen[0]["losses"])
    assert {"precision", "recall", "map50"} <= set(result.metrics)
    detector = load_detector(result.best_weights, CLASSES)
    assert detector.model_names == dict(enumerate(CLASSES))
    _, items = tiny_dataset
    images = [cv2.imread(str(it.image_path), cv2.IMREAD_GRAYSCALE) for it in items[:4]]
    with no_network():
        predictions = detector.predict(images, conf=0.0001)
    assert len(predictions) == 4
    boxes = [b for frame in predictions for b in frame]
    assert all(b.label in CLASSES and 0 <= b.score <= 1 and b.x1 <= 64 for b in boxes)
    metrics = detection_metrics(predictions, [it.boxes for it in items[:4]], CLASSES)
    assert 0.0 <= metrics["all"]["map50"] <= 1.0


@pytest.mark.slow
def test_callback_returning_false_cancels(tiny_dataset, tmp_path: Path) -> None:
    from app.ml.yolo import train

    data_yaml, _ = tiny_dataset
    with no_network():
        result = train(data_yaml, tmp_path, epochs=5, imgsz=64, batch=8, on_epoch=lambda info: False)
    assert result.cancelled and result.epochs_run == 1 and result.best_weights.is_file()


@pytest.mark.slow
def test_class_names_must_map_onto_the_survey(tiny_model) -> None:
    from app.ml.yolo import load_detector

    result, _ = tiny_model
    survey = ["diver", "pot", "pan"]
    with pytest.raises(InputError, match=r"\['person'\] are not survey classes.*mapping"):
        load_detector(result.best_weights, survey)
    renamed = load_detector(result.best_weights, survey, {"person": "diver"})
    assert renamed.class_map == {0: "diver", 1: "pot", 2: "pan"}
    ignoring = load_detector(result.best_weights, survey, {"person": None})
    assert ignoring.class_map == {1: "pot", 2: "pan"}
    with pytest.raises(InputError, match="not survey classes"):
        load_detector(result.best_weights, survey, {"person": "seal"})


def test_files_that_are_not_detection_models_are_refused(tmp_path: Path) -> None:
    from app.ml.yolo import load_detector, train

    with pytest.raises(InputError, match="not found"):
        load_detector(tmp_path / "missing.pt", CLASSES)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x80\x04 this is not a checkpoint")
    with pytest.raises(InputError, match="does not load"):
        load_detector(junk, CLASSES)
    with pytest.raises(InputError, match="not found"):
        train(tmp_path / "nothing.yaml", tmp_path / "run", epochs=1)
    (tmp_path / "data.yaml").write_text("path: .\n")
    with pytest.raises(InputError, match="weights file not found"):
        train(tmp_path / "data.yaml", tmp_path / "run", model="yolo11n.pt")  # never downloaded
    with pytest.raises(InputError, match="unknown model architecture"):
        train(tmp_path / "data.yaml", tmp_path / "run", model="nosuchnet.yaml")


@pytest.mark.slow
def test_a_classification_model_is_refused(tmp_path: Path) -> None:
    from app.ml.yolo import ensure_offline, load_detector

    ensure_offline()
    from ultralytics import YOLO

    path = tmp_path / "cls.pt"
    YOLO("yolo11n-cls.yaml").save(str(path))
    # Its pickle names classes no detection checkpoint holds: refused before anything is unpickled.
    with pytest.raises(InputError, match="refused: its pickle names .*ClassificationModel"):
        load_detector(path, CLASSES)
