"""How well `app.core.follow` keeps a box on its object: proposals at IOU >= 0.7 against the truth.

Run: `knots simulate /tmp/follow --pairs 60 --seed 3 --calibration-images 0` then
`python benchmarks/bench_follow.py /tmp/follow [--steps 10] [--param recentre=0 ...]`. Every truth
sonar box of a ping (the reviewer's correction, exact) is followed over the next `--steps` pings;
the object in each next ping is the truth box of its class that overlaps its box of the ping
before most. Per step it prints the share of proposals at IOU >= 0.7, the share a box of the
corrected size centred exactly on the truth would reach (the ceiling of keeping the size), and
the mean run of right proposals from the first step (what a reviewer accepts before correcting
again). Prints numbers; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import fields
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.core.boxes import iou  # noqa: E402
from app.core.follow import FollowParams, follow_box  # noqa: E402
from app.core.geometry import SonarSpec  # noqa: E402

GOOD_IOU = 0.7
Xyxy = tuple[float, float, float, float]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bundle", type=Path)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--param", action="append", default=[], help="a FollowParams field: name=value")
    args = parser.parse_args()
    known = {f.name for f in fields(FollowParams)}
    overrides = dict(p.split("=", 1) for p in args.param)
    unknown = sorted(set(overrides) - known)
    if unknown:
        parser.error(f"unknown parameter(s) {', '.join(unknown)}; use {', '.join(sorted(known))}")
    params = FollowParams(**{k: float(v) for k, v in overrides.items()})

    bundle: Path = args.bundle
    frames = sorted((bundle / "sonar").glob("*.png"))
    classes = json.loads((bundle / "survey.json").read_text())["classes"]
    images = [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in frames]
    height, width = images[0].shape
    geometry = SonarSpec.load(bundle / "sonar.json").geometry(height)

    def truth(i: int) -> list[tuple[str, Xyxy]]:
        out = []
        for line in (bundle / "truth" / "sonar" / f"{frames[i].stem}.txt").read_text().splitlines():
            if line.strip():
                cid, cx, cy, w, h = line.split()[:5]
                x, y, bw, bh = float(cx) * width, float(cy) * height, float(w) * width, float(h) * height
                out.append((classes[int(cid)], (x - bw / 2, y - bh / 2, x + bw / 2, y + bh / 2)))
        return out

    steps = args.steps
    right, ceiling, total = np.zeros(steps), np.zeros(steps), np.zeros(steps)
    runs: list[int] = []
    for k in range(len(frames) - 1):
        for cls, start in truth(k):
            if start[2] - start[0] < 3 or start[3] - start[1] < 3:
                continue
            later = range(k + 1, min(k + 1 + steps, len(frames)))
            track = follow_box(start, images[k], (images[j] for j in later), geometry, params)
            proposals = {p.frame: p.box for p in track.proposals}
            previous, run, broken = start, 0, False
            w, h = start[2] - start[0], start[3] - start[1]
            for step, j in enumerate(later):
                same = [b for c, b in truth(j) if c == cls]
                target = max(same, key=lambda b: iou(b, previous), default=None)
                if target is None or iou(target, previous) <= 0:
                    break  # the object is gone (or another one of its class is all there is)
                previous = target
                total[step] += 1
                cx, cy = (target[0] + target[2]) / 2, (target[1] + target[3]) / 2
                ceiling[step] += iou((cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2), target) >= GOOD_IOU
                ok = step in proposals and iou(proposals[step], target) >= GOOD_IOU
                right[step] += ok
                broken = broken or not ok
                run += not broken
            runs.append(run)
    result = {
        "bundle": str(bundle),
        "params": {f.name: getattr(params, f.name) for f in fields(FollowParams)},
        "corrections": len(runs),
        "right_share_per_step": [round(r / max(t, 1), 3) for r, t in zip(right, total, strict=True)],
        "ceiling_keeping_size_per_step": [
            round(c / max(t, 1), 3) for c, t in zip(ceiling, total, strict=True)
        ],
        "objects_per_step": [int(t) for t in total],
        "right_share_all_steps": round(float(right.sum() / max(total.sum(), 1)), 3),
        "ceiling_all_steps": round(float(ceiling.sum() / max(total.sum(), 1)), 3),
        "mean_run_of_right_proposals": round(float(np.mean(runs)) if runs else 0.0, 2),
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
