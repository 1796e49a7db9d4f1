"""The engine on real ARIS frames: the Marine Debris FLS water-tank set, range stage with given bands.

    .venv/bin/python benchmarks/accuracy_real.py PATH [--frames 0-1199] [--preset default --preset paper]
        [--jitter-deg 1] [--seed 0] [--cache DIR] [--workers N] [--json] [--empty-bands]

PATH is the set's ``watertank-segmentation`` folder (``Images/``, ``Masks/``, ``BoxAnnotations/``);
the data is read in place and never copied into the project. The frames are converted with
``knots convert-fan`` (app.core.formats.fanimages) into one sonar-only bundle per sonar set-up
(the set mixes two fans, see docs/formats.md), cached outside the repository, and evaluated with
``knots evaluate --bands truth``: each truth box's bearing extent is the band, exact and with each
edge moved by N(0, jitter) degrees (seeded). Printed per class and overall, for each preset and
band: objects, mean IOU and the share of objects overlapped (IOU > 0).

With ``--empty-bands`` it measures the detection test instead: per truth box, one "empty" band of
the same width in the same frame, placed (seeded) where the class mask has no object pixel over
the whole range window, goes through the same transfer as the truth band. Printed per preset, for
the tuning frames (0-799) and the confirmation frames (800-1199) apart: the share of object bands
whose box overlaps the object, and the share of empty bands that get a box (a false box).

Frames 1200-1867 are kept for an independent check: the script refuses them unless asked with
--held-out, and its default is 0-1199.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.cli.engine import evaluate_bundle  # noqa: E402
from app.core.formats import fanimages  # noqa: E402
from app.core.formats.fanimages import (  # noqa: E402
    FanDataset,
    convert_fan_images,
    fan_geometry,
    is_fan_bundle,
    parse_frame_selection,
)
from app.core.params import TransferParams, preset  # noqa: E402

TUNE_LAST = 799  # frames 0-799 tune the engine, 800-1199 confirm it

CLASSES = [
    "Bottle",
    "Can",
    "Chain",
    "Drink-carton",
    "Hook",
    "Propeller",
    "Shampoo-bottle",
    "Standing-bottle",
    "Tire",
    "Valve",
    "Wall",
]
IGNORE = ["Wall"]  # the tank's wall: not an object
FIRST_HELD_OUT = 1200
# The two fans of the set, measured on the mean of frames 0-1199 (docs/formats.md): apex from the
# straight edges, radii from the arcs, metres per pixel from the 0.5 m range ticks on the edges.
SETUPS: dict[str, dict[str, Any]] = {
    "wide window (1.35-5.58 m)": {
        "apex_px": [159.89, 603.05],
        "bearing_min_deg": -14.92,
        "bearing_max_deg": 14.92,
        "n_beams": 128,
        "near_px": 139.46,
        "far_px": 577.79,
        "m_per_px": 0.009657,
    },
    "near window (1.57-3.90 m, stretched)": {
        "apex_px": [159.99, 749.48],
        "bearing_min_deg": -14.92,
        "bearing_max_deg": 14.92,
        "n_beams": 128,
        "near_px": 291.3,
        "far_px": 721.94,
        "m_per_px": [0.006723, 0.005405],
    },
}


def _cache_dir(root: Path, frames: str, setup: dict[str, Any], cache: Path) -> Path:
    # The converter's own source is part of the key: a changed converter converts afresh.
    converter = hashlib.sha256(Path(fanimages.__file__).read_bytes()).hexdigest()
    key = json.dumps([str(root.resolve()), frames, setup, converter], sort_keys=True)
    return cache / hashlib.sha256(key.encode()).hexdigest()[:16]


def convert(root: Path, frames: str, cache: Path) -> dict[str, Path]:
    """One bundle per set-up, converted once and reused."""
    bundles = {}
    for name, setup in SETUPS.items():
        out = _cache_dir(root, frames, setup, cache)
        if not is_fan_bundle(out):
            started = time.perf_counter()
            dataset = FanDataset(
                root / "Images",
                fan_geometry(setup),
                CLASSES,
                boxes=root / "BoxAnnotations",
                masks_dir=root / "Masks",
                ignore=IGNORE,
                frames=frames,
                skip_other_fans=True,
                name=f"ARIS water tank, {name}",
            )
            sensor = convert_fan_images(dataset, out, force=out.exists())
            print(
                f"converted {sensor['n_frames']} frames ({name}) in "
                f"{time.perf_counter() - started:.0f} s -> {out}",
                file=sys.stderr,
            )
        bundles[name] = out
    return bundles


def _combine(tables: list[dict[str, dict[str, Any]]]) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for name in [*CLASSES[:-1], "all"]:
        n = sum(t[name]["n"] for t in tables if name in t)
        overlap = sum(t[name]["n_overlap"] for t in tables if name in t)
        iou_sum = sum(t[name]["mean_iou"] * t[name]["n"] for t in tables if name in t)
        out[name] = {
            "n": n,
            "n_overlap": overlap,
            "mean_iou": iou_sum / n if n else 0.0,
            "share_overlapped": overlap / n if n else 0.0,
        }
    return out


def _empty_band_frame(
    bundle: Any, sampler: Any, masks: Path, params: TransferParams, index: int, seed: int
) -> dict[str, Any]:
    """One frame: per truth box, its band and an empty band of the same width; what each gets."""
    import cv2
    import numpy as np

    from app.cli.engine import given_bands, transfer_given_bands
    from app.core.boxes import iou

    rec = bundle.sonar_frames[index]
    number = fanimages.frame_number(Path(rec.file))
    assert number is not None and number < FIRST_HELD_OUT, rec.file
    truth = bundle.truth_sonar_boxes(rec) or []
    out = {"frame": number, "objects": 0, "overlapped": 0, "empty": 0, "false_boxes": 0}
    if not truth:
        return out
    geometry = bundle.geometry()
    mask = cv2.imread(str(masks / Path(rec.file).name), cv2.IMREAD_GRAYSCALE)
    polar = sampler.polar(mask, nearest=True)
    wall = CLASSES.index("Wall") + 1
    taken = np.r_[((polar > 0) & (polar != wall)).any(axis=0), False]
    for box in truth:
        taken[max(0, int(np.floor(box.x0))) : int(np.ceil(box.x1))] = True
    rng = np.random.default_rng([seed, number])
    image = bundle.read_sonar(rec)
    bands = given_bands(truth, geometry, 0.0, rng)
    result = transfer_given_bands(image, geometry, bands, params)
    for detection in result.boxes:
        out["overlapped"] += iou(detection.box.xyxy, truth[detection.optical_index].xyxy) > 0
    out["objects"] = len(truth)
    empty = []
    for box in truth:
        width = int(np.ceil(box.x1 - box.x0))
        starts = [c for c in range(geometry.n_beams - width + 1) if not taken[c : c + width].any()]
        if starts:
            c0 = float(starts[int(rng.integers(len(starts)))])
            deg0 = float(geometry.bearing_deg_at(c0)) + geometry.yaw_offset_deg
            deg1 = float(geometry.bearing_deg_at(c0 + box.x1 - box.x0)) + geometry.yaw_offset_deg
            empty.append((box.label, deg0, deg1))
    out["empty"] = len(empty)
    # One band at a time: an empty band is judged on its own, as a user's moved box would be.
    out["false_boxes"] = sum(
        bool(transfer_given_bands(image, geometry, [band], params).boxes) for band in empty
    )
    return out


def empty_bands(bundles: dict[str, Path], presets: list[str], seed: int) -> None:
    """The detection test on real frames: object bands overlapped against empty bands boxed."""
    from app.core.bundle import load_bundle
    from app.core.formats.fanimages import FanSampler

    print("class-free bands (no object pixel over the range window) of each truth box's width")
    print(
        f"{'preset':10} {'frames':>9} {'objects':>8} {'overlapped':>11} "
        f"{'empty bands':>12} {'false boxes':>12}"
    )
    for preset_name in presets:
        params = preset(preset_name)
        rows: dict[str, list[dict[str, Any]]] = {
            f"0-{TUNE_LAST}": [],
            f"{TUNE_LAST + 1}-{FIRST_HELD_OUT - 1}": [],
        }
        for bundle_path in bundles.values():
            bundle = load_bundle(bundle_path, check_images=False)
            sonar = json.loads((bundle_path / "sensor.json").read_text())["sonar"]
            sampler = FanSampler.build(fan_geometry(sonar["fan_geometry"]), *sonar["image_size_px"])
            masks = Path(sonar["masks"])
            for index in range(len(bundle.sonar_frames)):
                found = _empty_band_frame(bundle, sampler, masks, params, index, seed)
                rows[next(iter(rows)) if found["frame"] <= TUNE_LAST else list(rows)[1]].append(found)
        for frames, found in rows.items():
            n = sum(f["objects"] for f in found)
            overlapped = sum(f["overlapped"] for f in found)
            empty = sum(f["empty"] for f in found)
            false_boxes = sum(f["false_boxes"] for f in found)
            print(
                f"{preset_name:10} {frames:>9} {n:8d} {100 * overlapped / max(n, 1):10.1f}% "
                f"{empty:12d} {100 * false_boxes / max(empty, 1):11.1f}%"
            )


def _band_name(jitter_deg: float) -> str:
    return "exact" if jitter_deg == 0 else f"jitter {jitter_deg:g} deg"


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("path", type=Path, help="the watertank-segmentation folder")
    parser.add_argument("--frames", default=f"0-{FIRST_HELD_OUT - 1}", help="frame numbers (default 0-1199)")
    parser.add_argument(
        "--preset", action="append", help="preset(s) to evaluate (default: default and paper)"
    )
    parser.add_argument(
        "--jitter-deg", type=float, default=1.0, help="band edge jitter, degrees (0: exact only)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--cache",
        type=Path,
        default=Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "knots" / "accuracy_real",
        help="where the converted bundles are kept (outside the repository)",
    )
    parser.add_argument(
        "--held-out", action="store_true", help="allow frames >= 1200 (the independent check)"
    )
    parser.add_argument("--workers", type=int, default=1, help="processes (the table does not depend on it)")
    parser.add_argument("--json", action="store_true", help="print the table as JSON")
    parser.add_argument(
        "--empty-bands",
        action="store_true",
        help="measure the detection test: object bands overlapped against empty bands given a box",
    )
    args = parser.parse_args()
    ranges = parse_frame_selection(args.frames)
    if any(hi >= FIRST_HELD_OUT for _, hi in ranges) and not args.held_out:
        parser.error(
            f"frames {FIRST_HELD_OUT}-1867 are kept for an independent check; pass --held-out for it"
        )
    root = args.path
    for folder in ("Images", "Masks", "BoxAnnotations"):
        if not (root / folder).is_dir():
            parser.error(f"{root / folder} not found: PATH is the watertank-segmentation folder")
    presets = args.preset or ["default", "paper"]
    jitters = [0.0] + ([args.jitter_deg] if args.jitter_deg > 0 else [])
    bundles = convert(root, args.frames, args.cache)
    if args.empty_bands:
        empty_bands(bundles, presets, args.seed)
        return
    results: dict[str, Any] = {"frames": args.frames, "seed": args.seed, "setups": {}, "runs": []}
    for name, bundle in bundles.items():
        sensor = json.loads((bundle / "sensor.json").read_text())["sonar"]
        results["setups"][name] = {"frames": sensor["n_frames"], "geometry": sensor["fan_geometry"]}
    for preset_name in presets:
        params = preset(preset_name)
        for jitter in jitters:
            started = time.perf_counter()
            per_setup = {
                name: evaluate_bundle(
                    bundle,
                    "truth",
                    params,
                    progress=False,
                    bands="truth",
                    band_jitter_deg=jitter,
                    seed=args.seed,
                    workers=args.workers,
                )["table"]
                for name, bundle in bundles.items()
            }
            results["runs"].append(
                {
                    "preset": preset_name,
                    "jitter_deg": jitter,
                    "table": _combine(list(per_setup.values())),
                    "by_setup": {name: _combine([table])["all"] for name, table in per_setup.items()},
                    "seconds": round(time.perf_counter() - started, 1),
                }
            )
    if args.json:
        print(json.dumps(results, indent=2))
        return
    n_frames = sum(s["frames"] for s in results["setups"].values())
    print(
        f"Marine Debris FLS water tank, frames {args.frames} ({n_frames} frames), "
        f"--bands truth, seed {args.seed}"
    )
    for name, setup in results["setups"].items():
        print(f"  {name}: {setup['frames']} frames")
    header = ["class", "n"] + [f"{run['preset']} {_band_name(run['jitter_deg'])}" for run in results["runs"]]
    print()
    print(f"{header[0]:16} {header[1]:>5} " + " ".join(f"{h:>19}" for h in header[2:]))
    print(f"{'':16} {'':>5} " + " ".join(f"{'IOU  overlapped':>19}" for _ in results["runs"]))
    for name in [*CLASSES[:-1], "all"]:
        n = results["runs"][0]["table"][name]["n"]
        cells = [
            f"{run['table'][name]['mean_iou']:.3f} {100 * run['table'][name]['share_overlapped']:8.1f}%"
            for run in results["runs"]
        ]
        print(f"{name:16} {n:5d} " + " ".join(f"{c:>19}" for c in cells))
    print()
    for run in results["runs"]:
        parts = ", ".join(
            f"{name.split(' (')[0]} {row['mean_iou']:.3f} ({row['n']})"
            for name, row in run["by_setup"].items()
        )
        print(f"  {run['preset']}, {_band_name(run['jitter_deg'])}: {parts}; {run['seconds']:.0f} s")


if __name__ == "__main__":
    main()
