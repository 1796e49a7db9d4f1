"""Export speed: 10,000 pairs to a polar Ultralytics YOLO data set (hard links), and with copies.

Usage: python benchmarks/bench_export.py [--pairs 10000] [--beams 128] [--ranges 200] [--json]

Hard-linking does not depend on the image size; copying does, so the copy figure is quoted
for the image size given. Prints pairs/s for each mode.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.core.boxes import Box  # noqa: E402
from app.core.exchange import ExportItem, export_labelstudio, export_yolo  # noqa: E402

CLASSES = ["person", "pot", "pan"]


def make_store(folder: Path, pairs: int, beams: int, ranges: int) -> list[ExportItem]:
    rng = np.random.default_rng(0)
    folder.mkdir(parents=True)
    base = rng.integers(0, 80, (ranges, beams), dtype=np.uint8)
    ok, encoded = cv2.imencode(".png", base)
    assert ok
    data = encoded.tobytes()
    items = []
    for i in range(pairs):
        path = folder / f"sonar_{i:06d}.png"
        path.write_bytes(data)  # distinct files, like a content-addressed store
        boxes = [Box(10.0 + k, 20.0, 30.0 + k, 60.0, CLASSES[k % 3], 0.9) for k in range(i % 3)]
        items.append(ExportItem(f"sonar_{i:06d}", path, beams, ranges, i * 0.1, boxes, False, None))
    return items


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--pairs", type=int, default=10_000)
    parser.add_argument("--beams", type=int, default=128)
    parser.add_argument("--ranges", type=int, default=200)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="knots-bench-export-"))
    try:
        items = make_store(root / "store", args.pairs, args.beams, args.ranges)
        results: dict[str, float] = {"pairs": args.pairs}
        for name, link in (("yolo_polar_link", True), ("yolo_polar_copy", False)):
            t0 = time.perf_counter()
            report = export_yolo(items, root / name, CLASSES, link=link)
            elapsed = time.perf_counter() - t0
            results[f"{name}_pairs_per_s"] = round(args.pairs / elapsed, 1)
            assert report.linked + report.copied == args.pairs
        t0 = time.perf_counter()
        export_labelstudio(items, root / "ls", CLASSES)
        results["labelstudio_json_pairs_per_s"] = round(args.pairs / (time.perf_counter() - t0), 1)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    if args.json:
        print(json.dumps(results))
    else:
        for key, value in results.items():
            print(f"{key:32s} {value}")


if __name__ == "__main__":
    main()
