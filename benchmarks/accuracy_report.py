"""Accuracy of the transfer on a simulated bundle: the Table, then every truth box's fate by cause.

    .venv/bin/python benchmarks/accuracy_report.py BUNDLE [--preset default|paper]

Causes of a truth box with IOU 0: not in the optical frame (outside the camera's field of view, or
inside it but not shown: past the optical visibility or hidden), no optical box of its class over
its columns (detector miss), the engine found nothing for that optical box, or it chose a wrong range.
"""

from __future__ import annotations

import argparse
import collections
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.cli.engine import evaluate_bundle  # noqa: E402
from app.core.boxes import iou  # noqa: E402
from app.core.bundle import load_bundle  # noqa: E402
from app.core.params import preset  # noqa: E402
from app.core.transfer import in_camera_view, label_bundle, optical_band  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("bundle", type=Path)
    parser.add_argument("--preset", default="default")
    args = parser.parse_args()
    params = preset(args.preset)
    report = evaluate_bundle(args.bundle, "truth", params, progress=False)
    print(f"{'class':8} {'n':>4} {'overlap':>7} {'>0.5':>5} {'mean IOU':>14} {'overlapping':>14} "
          f"{'not in optical':>14} {'all truth':>14}")
    for name, row in report["table"].items():
        full = row.get("all_truth", row)
        print(f"{name:8} {row['n']:4d} {row['n_overlap']:7d} {row['n_iou_gt_05']:5d} "
              f"{row['mean_iou']:.3f}+-{row['mean_iou_se']:.3f} {row['mean_iou_overlap']:.3f}+-"
              f"{row['mean_iou_overlap_se']:.3f} {row.get('not_in_optical', 0):14d} "
              f"{full['n']:5d}: {full['mean_iou']:.3f}")

    bundle = load_bundle(args.bundle, check_images=False)
    geometry, camera = bundle.geometry(), bundle.camera
    fov = camera.box_azimuth_deg((0.0, 0.0, float(camera.width), float(camera.height)))
    causes: dict[str, collections.Counter[str]] = collections.defaultdict(collections.Counter)
    indices = [i for i, r in enumerate(bundle.sonar_frames) if bundle.truth_sonar_boxes(r) is not None]
    for result in label_bundle(bundle, params, indices=indices):
        refs = bundle.truth_sonar_boxes(bundle.sonar_frames[result.sonar_index]) or []
        otruth = (bundle.truth_optical_boxes(bundle.optical_frames[result.optical_index]) or []
                  if result.optical_index >= 0 else [])
        seen = in_camera_view(refs, otruth, camera, geometry)
        optical = result.optical_boxes or []
        for ref, shown in zip(refs, seen, strict=True):
            ious = [iou(d.box.xyxy, ref.xyxy) for d in result.boxes if d.box.label == ref.label]
            best = max(ious, default=0.0)
            if best > 0:
                causes[ref.label]["found"] += 1
                continue
            if not shown:
                lo = float(geometry.bearing_deg_at(ref.x0)) + geometry.yaw_offset_deg
                hi = float(geometry.bearing_deg_at(ref.x1)) + geometry.yaw_offset_deg
                outside = hi < fov[0] or lo > fov[1]
                causes[ref.label]["outside camera FOV" if outside else "in FOV, not shown optically"] += 1
                continue
            bands = [(i, optical_band(b, camera, geometry, params)) for i, b in enumerate(optical)
                     if b.label == ref.label]
            over = [i for i, (c0, c1) in bands if c0 < ref.x1 and ref.x0 < c1]
            if not over:
                causes[ref.label]["no optical box"] += 1
            elif any(d.optical_index in over for d in result.boxes):
                causes[ref.label]["wrong range"] += 1
            else:
                causes[ref.label]["engine found nothing"] += 1
    for label, counter in causes.items():
        print(label, dict(counter))


if __name__ == "__main__":
    main()
