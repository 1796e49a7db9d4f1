"""A tiny YOLO model trained once per session on synthetic frames, fully offline."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

# Before anything imports Ultralytics: its settings and fonts go to a throwaway folder.
os.environ.setdefault("YOLO_CONFIG_DIR", tempfile.mkdtemp(prefix="knots-yolo-config-"))
os.environ["YOLO_OFFLINE"] = "1"
os.environ.setdefault("YOLO_VERBOSE", "False")

import pytest  # noqa: E402
from yolo_helpers import CLASSES, no_network, synthetic_items  # noqa: E402

from app.core.exchange import ExportItem, export_yolo  # noqa: E402


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[ExportItem]]:
    root = tmp_path_factory.mktemp("yolo-data")
    items = synthetic_items(root / "store")
    export_yolo(items, root / "export", CLASSES, seed=0)
    return root / "export" / "data.yaml", items


@pytest.fixture(scope="session")
def tiny_model(tiny_dataset, tmp_path_factory: pytest.TempPathFactory):
    """One epoch of yolo11n.yaml on 16 frames at 64 px (a few seconds on CPU)."""
    from app.ml.yolo import train

    data_yaml, _ = tiny_dataset
    seen: list[dict] = []
    with no_network():
        result = train(data_yaml, tmp_path_factory.mktemp("yolo-run"), model="yolo11n.yaml", epochs=1,
                       imgsz=64, batch=8, device="cpu", on_epoch=seen.append)
    return result, seen
