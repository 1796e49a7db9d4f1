"""Compare simulated sonar frames with real ones: background histogram shape, speckle correlation
length against the resolution cell, and echo-to-background contrast (docs/simulator.md).

    python benchmarks/sim_realism.py --real PATH/watertank-segmentation --sim BUNDLE [--sim BUNDLE ...]

PATH is the Marine Debris FLS water-tank segmentation set (ARIS Explorer 3000 fan images with
class masks); only frames marine-debris-aris3k-N.png with N < 1200 are read. Nothing of it is
stored. The fan geometry is the one measured in issue 12: apex (159.4, 600.9) px, bearings -15 to
+15 deg, radius 144-574 px, 1 px = 1 cm; frames are remapped to 128 beams x 430 one-cm rows.
"""

from __future__ import annotations

import argparse
import json
import math
import re
from pathlib import Path

import cv2
import numpy as np

APEX_PX = (159.4, 600.9)
RADIUS_PX = (144, 574)
HALF_FOV_DEG = 15.0
ARIS_BEAMS = 128
# ARIS Explorer 3000 at 3 MHz: about 0.3 deg horizontal beam width; its few-mm range resolution is
# finer than the 1 cm pixels of these images, so the range cell is one pixel.
ARIS_BEAMWIDTH_DEG = 0.3
LAST_TUNING_FRAME = 1199


def half_width(profile: np.ndarray) -> float:
    """Lag (interpolated) where a normalised autocorrelation first falls to 0.5."""
    for k in range(1, profile.size):
        if profile[k] < 0.5:
            return k - 1 + (profile[k - 1] - 0.5) / (profile[k - 1] - profile[k])
    return float("nan")


def frame_stats(polar: np.ndarray, background: np.ndarray) -> dict[str, float]:
    """Histogram shape and correlation lengths of the background of one polar frame (rows = range)."""
    image = polar.astype(np.float64)
    counts = background.sum(axis=1)
    rows = counts > 0.5 * image.shape[1]
    row_mean = np.where(rows, (image * background).sum(axis=1) / np.maximum(counts, 1), np.nan)
    ratio = image[rows] / np.maximum(row_mean[rows, None], 1e-6)
    values = ratio[background[rows]]
    intensity = values**2
    centred = np.where(background[rows], image[rows] - row_mean[rows, None], 0.0)
    power = np.abs(np.fft.fft2(centred, s=(2 * centred.shape[0], 2 * centred.shape[1]))) ** 2
    corr = np.real(np.fft.ifft2(power))
    corr /= corr[0, 0]
    return {
        "cv": float(values.std() / values.mean()),
        "m2": float((intensity**2).mean() / intensity.mean() ** 2),
        "zero": float((image[rows][background[rows]] == 0).mean()),
        "level": float(np.nanmedian(row_mean) / 255),
        "fwhm_cols": 2 * half_width(corr[0, :60]),
        "fwhm_rows": 2 * half_width(corr[:60, 0]),
    }


def contrast_db(image: np.ndarray, box: tuple[int, int, int, int], background: np.ndarray) -> float | None:
    """90th percentile inside the box over the median background of the same rows, in dB of amplitude."""
    x0, y0, x1, y1 = box
    inside = image[y0:y1, x0:x1]
    around = image[y0:y1][background[y0:y1]]
    if inside.size < 4 or around.size < 50 or np.median(around) <= 0:
        return None
    return 20 * math.log10(max(float(np.percentile(inside, 90)), 1.0) / float(np.median(around)))


def real_frames(folder: Path, step: int) -> list[Path]:
    numbered = []
    for path in (folder / "Images").glob("marine-debris-aris3k-*.png"):
        match = re.fullmatch(r"marine-debris-aris3k-(\d+)\.png", path.name)
        if match and int(match.group(1)) <= LAST_TUNING_FRAME:
            numbered.append((int(match.group(1)), path))
    return [p for n, p in sorted(numbered) if n % step == 0]


def real_stats(folder: Path, step: int) -> tuple[list[dict[str, float]], list[float]]:
    radius = np.arange(*RADIUS_PX, dtype=np.float32)
    theta = np.radians(np.linspace(-HALF_FOV_DEG, HALF_FOV_DEG, ARIS_BEAMS)).astype(np.float32)
    map_x = APEX_PX[0] + radius[:, None] * np.sin(theta)[None, :]
    map_y = APEX_PX[1] - radius[:, None] * np.cos(theta)[None, :]
    stats, contrasts = [], []
    for path in real_frames(folder, step):
        fan = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        mask = cv2.imread(str(folder / "Masks" / path.name), cv2.IMREAD_GRAYSCALE)
        polar = cv2.remap(fan, map_x, map_y, cv2.INTER_NEAREST)
        # Mask value 11 is the tank's wall, 1-10 the objects.
        polar_objects = cv2.remap(mask, map_x, map_y, cv2.INTER_NEAREST) > 0
        background = ~(cv2.dilate(polar_objects.astype(np.uint8), np.ones((15, 7), np.uint8)) > 0)
        stats.append(frame_stats(polar, background))
        fan_background = (cv2.dilate(mask, np.ones((9, 9), np.uint8)) == 0) & (fan > 0)
        for value in np.unique(mask[(mask > 0) & (mask < 11)]):
            ys, xs = np.nonzero(mask == value)
            found = contrast_db(fan, (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1), fan_background)
            if found is not None:
                contrasts.append(found)
    return stats, contrasts


def sim_stats(bundle: Path, step: int) -> tuple[list[dict[str, float]], list[float], dict[str, float]]:
    from app.core.boxes import read_yolo
    from app.core.geometry import SonarSpec
    from app.core.sim.config import SimConfig
    from app.core.sim.sonar import main_lobe_cols, range_resolution_m

    survey = json.loads((bundle / "survey.json").read_text())
    known = SimConfig.__dataclass_fields__
    settings = {
        k: tuple(v) if isinstance(v, list) else v for k, v in survey["simulator"].items() if k in known
    }
    config = SimConfig(**settings)
    spec = SonarSpec.load(bundle / "sonar.json")
    names = sorted(p.name for p in (bundle / "sonar").glob("*.png"))[::step]
    stats, contrasts = [], []
    for name in names:
        image = cv2.imread(str(bundle / "sonar" / name), cv2.IMREAD_GRAYSCALE)
        rows, cols = image.shape
        geometry = spec.geometry(rows)
        boxes = read_yolo(
            bundle / "truth" / "sonar" / f"{Path(name).stem}.txt", cols, rows, survey["classes"]
        )
        occupied = np.zeros(image.shape, np.uint8)
        first_row = int(math.ceil(geometry.y_at_range(config.blanking_m + 0.2)))
        occupied[:first_row] = 1
        for box in boxes:
            occupied[int(box.y0) : int(math.ceil(box.y1)), int(box.x0) : int(math.ceil(box.x1))] = 1
        background = ~(cv2.dilate(occupied, np.ones((9, 9), np.uint8)) > 0)
        stats.append(frame_stats(image, background))
        for box in boxes:
            pixel_box = (int(box.x0), int(box.y0), int(math.ceil(box.x1)), int(math.ceil(box.y1)))
            found = contrast_db(image, pixel_box, background)
            if found is not None:
                contrasts.append(found)
    step_m = geometry.range_step_m
    cell = {"cols": main_lobe_cols(config), "rows": range_resolution_m(config, geometry) / step_m}
    return stats, contrasts, cell


def summary(name: str, stats: list[dict[str, float]], contrasts: list[float], cell: dict[str, float]) -> None:
    def med(key: str) -> float:
        return float(np.nanmedian([s[key] for s in stats]))

    q = np.percentile(contrasts, [10, 50, 90]) if contrasts else [float("nan")] * 3
    print(
        f"{name:<28} frames {len(stats):>3}  amp CV {med('cv'):.2f}  <I^2>/<I>^2 {med('m2'):.2f}  "
        f"zeros {100 * med('zero'):.1f} %  level {med('level'):.2f}  "
        f"corr FWHM {med('fwhm_cols'):.1f} cols ({med('fwhm_cols') / cell['cols']:.1f} cells) x "
        f"{med('fwhm_rows'):.1f} rows ({med('fwhm_rows') / cell['rows']:.1f} cells)  "
        f"contrast dB p10/50/90 {q[0]:.1f} / {q[1]:.1f} / {q[2]:.1f} (n={len(contrasts)})"
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--real", type=Path, help="watertank-segmentation folder (frames N < 1200 only)")
    parser.add_argument("--sim", type=Path, action="append", default=[], help="simulated bundle")
    parser.add_argument("--real-step", type=int, default=10, help="use every k-th real frame")
    parser.add_argument("--sim-step", type=int, default=3, help="use every k-th simulated frame")
    args = parser.parse_args()
    if args.real:
        stats, contrasts = real_stats(args.real, args.real_step)
        beam_cols = ARIS_BEAMWIDTH_DEG / (2 * HALF_FOV_DEG / (ARIS_BEAMS - 1))
        summary("ARIS 3000 water tank", stats, contrasts, {"cols": beam_cols, "rows": 1.0})
    for bundle in args.sim:
        stats, contrasts, cell = sim_stats(bundle, args.sim_step)
        summary(bundle.name, stats, contrasts, cell)


if __name__ == "__main__":
    main()
