"""Synthetic detection frames and a network guard for the ML tests."""

from __future__ import annotations

import contextlib
import os
import socket
import tempfile
from collections.abc import Iterator
from pathlib import Path

# Before anything imports Ultralytics: its settings and fonts go to a throwaway folder.
os.environ.setdefault("YOLO_CONFIG_DIR", tempfile.mkdtemp(prefix="knots-yolo-config-"))
os.environ["YOLO_OFFLINE"] = "1"

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from app.core.boxes import Box  # noqa: E402
from app.core.exchange import ExportItem  # noqa: E402

CLASSES = ["person", "pot", "pan"]
SIZE = 64


def synthetic_items(folder: Path, n: int = 16, seed: int = 0) -> list[ExportItem]:
    """Dark speckled frames with one or two bright blocks: person tall, pot square, pan wide."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    shapes = {"person": (8, 24), "pot": (12, 12), "pan": (24, 8)}
    items = []
    for i in range(n):
        image = rng.integers(0, 50, (SIZE, SIZE), dtype=np.uint8)
        boxes = []
        for label in rng.choice(CLASSES, size=int(rng.integers(1, 3)), replace=False):
            w, h = shapes[str(label)]
            x0, y0 = int(rng.integers(0, SIZE - w)), int(rng.integers(0, SIZE - h))
            image[y0:y0 + h, x0:x0 + w] = 230
            boxes.append(Box(float(x0), float(y0), float(x0 + w), float(y0 + h), str(label)))
        path = folder / f"frame_{i:03d}.png"
        cv2.imwrite(str(path), image)
        items.append(ExportItem(path.stem, path, SIZE, SIZE, i * 5.0, boxes))
    return items


def _refuse(*args: object, **kwargs: object) -> None:
    raise AssertionError(f"network access attempted: {args!r}")


@contextlib.contextmanager
def no_network() -> Iterator[None]:
    """Fail loudly if anything tries to resolve a name or open a connection (downloads)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(socket, "getaddrinfo", _refuse)
        mp.setattr(socket.socket, "connect", _refuse)
        mp.setattr(socket, "create_connection", _refuse)
        yield
