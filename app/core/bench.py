"""`knots bench`: time the whole per-pair path (preprocessing + transfer of two optical boxes).

The frames are 512-beam x 1500-range polar images made here with the features that cost time in
real data (speckle, a range-dependent noise floor, a seabed, bright objects with sidelobes), so the
benchmark runs anywhere without a bundle.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from app.core.boxes import Box
from app.core.geometry import SonarGeometry, bearing_table_deg
from app.core.optics import CameraModel
from app.core.params import TransferParams, preset
from app.core.preprocess import preprocess
from app.core.transfer import transfer

# Where `make bench` installs OpenCV contrib apart from the project's cv2 (see contrib_diffusion_ms).
CONTRIB_ENV = "KNOTS_CONTRIB_PATH"
BENCH_BEAMS = 512
BENCH_RANGES = 1500


@dataclass
class SyntheticObject:
    label: str
    range_m: float
    bearing_deg: float
    size_m: float
    strength: float  # peak grey level of the object's return before speckle


@dataclass
class SyntheticPair:
    image: np.ndarray
    optical_boxes: list[Box]
    truth_boxes: list[Box]


def bench_geometry(n_beams: int = BENCH_BEAMS, n_ranges: int = BENCH_RANGES) -> SonarGeometry:
    return SonarGeometry(0.0, 20.0, n_ranges, bearing_table_deg(90.0, n_beams, "sine"))


def bench_camera() -> CameraModel:
    """A 95-degree wide-angle camera with strong barrel distortion, like the paper's Arducam."""
    fx = 640.0 / math.tan(math.radians(47.5))
    return CameraModel(1280, 720, fx, fx, 640.0, 360.0, (-0.3, 0.08, 0.0, 0.0, 0.0))


def synthetic_pair(
    objects: list[SyntheticObject],
    geometry: SonarGeometry,
    camera: CameraModel,
    seed: int = 0,
    seabed_m: float | None = 5.0,
) -> SyntheticPair:
    """A polar frame with the given objects and the optical boxes a detector would give for them."""
    rng = np.random.default_rng(seed)
    rows, cols = geometry.shape
    ranges = geometry.ranges_m()[:, None]
    range_frac = ranges / geometry.range_max_m
    # Noise floor rising with range (TVG), quiet near field; Rayleigh amplitude speckle.
    floor = 3.0 + 14.0 * range_frac**1.5
    image = rng.rayleigh(1.0, size=(rows, cols)) * floor
    if seabed_m is not None:
        bed = np.where(ranges >= seabed_m, 30.0 * np.exp(-(ranges - seabed_m) / 7.0), 0.0)
        image += bed * rng.exponential(1.0, size=(rows, cols))
    bearings = geometry.bearings_deg
    truths: list[Box] = []
    optical: list[Box] = []
    for obj in objects:
        half_deg = math.degrees(math.atan(obj.size_m / 2 / obj.range_m))
        in_cols = np.flatnonzero(np.abs(bearings - obj.bearing_deg) <= half_deg)
        if in_cols.size == 0:
            continue
        c0, c1 = int(in_cols[0]), int(in_cols[-1]) + 1
        depth_m = max(0.6 * obj.size_m, 0.12)
        r0 = int(round(float(geometry.y_at_range(obj.range_m) - 0.5)))
        r1 = int(round(float(geometry.y_at_range(obj.range_m + depth_m) - 0.5))) + 1
        r0, r1 = max(r0, 0), min(r1, rows)
        if r1 <= r0:
            continue
        profile = np.exp(-np.linspace(0.0, 2.0, r1 - r0))[:, None]
        return_db = obj.strength * profile * rng.gamma(4.0, 0.25, size=(r1 - r0, c1 - c0))
        image[r0:r1, c0:c1] += return_db
        # Sidelobes: the same rows, all beams, decaying with beam distance (the paper's ringing).
        beam_dist = np.minimum(np.abs(np.arange(cols) - c0), np.abs(np.arange(cols) - (c1 - 1)))
        lobes = 0.12 * obj.strength * np.abs(np.sinc(beam_dist / 6.0 + 0.5)) / (1 + beam_dist / 40.0)
        lobes[c0:c1] = 0
        image[r0:r1] += profile * lobes[None, :] * rng.exponential(1.0, size=(r1 - r0, cols))
        # Acoustic shadow behind the object.
        image[r1 : min(rows, r1 + int(2.0 / geometry.range_step_m)), c0:c1] *= 0.25
        truths.append(Box(float(c0), float(r0), float(c1), float(r1), obj.label))
        optical.append(_optical_box(obj, camera))
    frame = np.clip(image, 0, 255).astype(np.uint8)
    return SyntheticPair(frame, optical, truths)


def _optical_box(obj: SyntheticObject, camera: CameraModel) -> Box:
    az = math.radians(obj.bearing_deg + 0.0)
    centre = np.array([obj.range_m * math.sin(az), 0.0, obj.range_m * math.cos(az)])
    half = obj.size_m / 2
    offsets = np.array([[dx, dy, 0.0] for dx in (-half, half) for dy in (-half, half)])
    pixels = camera.project(centre + offsets)
    x0, y0 = np.clip(pixels.min(axis=0), 0, [camera.width, camera.height])
    x1, y1 = np.clip(pixels.max(axis=0), 0, [camera.width, camera.height])
    return Box(float(x0), float(y0), float(x1), float(y1), obj.label, 0.9)


def bench_pairs(count: int = 6, seed: int = 0) -> list[SyntheticPair]:
    """Frames with two objects each (the benchmark's "two optical boxes")."""
    geometry, camera = bench_geometry(), bench_camera()
    rng = np.random.default_rng(seed)
    pairs = []
    for index in range(count):
        objects = [
            SyntheticObject("person", float(rng.uniform(2.5, 6.0)), float(rng.uniform(-30, -5)), 1.2, 140.0),
            SyntheticObject("pot", float(rng.uniform(2.0, 5.0)), float(rng.uniform(5, 30)), 0.4, 160.0),
        ]
        pairs.append(synthetic_pair(objects, geometry, camera, seed=seed * 1000 + index))
    return pairs


def _time_pairs(
    pairs: list[SyntheticPair], params: TransferParams, n: int
) -> tuple[list[float], dict[str, list[float]]]:
    geometry, camera = bench_geometry(), bench_camera()
    per_pair: list[float] = []
    stages: dict[str, list[float]] = {}
    for index in range(n):
        pair = pairs[index % len(pairs)]
        timings: dict[str, float] = {}
        start = time.perf_counter()
        st = preprocess(pair.image, geometry, params, timings=timings)
        mid = time.perf_counter()
        transfer(pair.image, geometry, pair.optical_boxes, camera, params, stages=st)
        end = time.perf_counter()
        timings["transfer"] = (end - mid) * 1e3
        per_pair.append((end - start) * 1e3)
        for name, value in timings.items():
            stages.setdefault(name, []).append(value)
    return per_pair, stages


_BENCH: dict[str, Any] = {}


def _bench_init(params: TransferParams, barrier: Any) -> None:
    cv2.setNumThreads(1)
    _BENCH["params"] = params
    _BENCH["barrier"] = barrier
    _BENCH["pairs"] = bench_pairs()


def _bench_worker(n: int) -> tuple[int, float, float]:
    params, pairs = _BENCH["params"], _BENCH["pairs"]
    _time_pairs(pairs, params, 3)  # warm caches before the synchronised start
    _BENCH["barrier"].wait()
    start = time.perf_counter()
    _time_pairs(pairs, params, n)
    return n, start, time.perf_counter()


_CONTRIB_SCRIPT = """
import json, statistics, sys, time
import numpy as np
import cv2
if not hasattr(cv2, "ximgproc"):
    print(json.dumps({"error": "cv2 at " + cv2.__file__ + " has no ximgproc (not the contrib build)"}))
    sys.exit(0)
cv2.setNumThreads(1)
frame = cv2.cvtColor(np.load(sys.argv[1]), cv2.COLOR_GRAY2BGR)  # it takes 8-bit 3-channel only
times = []
for i in range(int(sys.argv[2]) + 2):
    start = time.perf_counter()
    cv2.ximgproc.anisotropicDiffusion(frame, 0.125, 30.0 / 255.0, 10)
    if i >= 2:
        times.append((time.perf_counter() - start) * 1e3)
print(json.dumps({"ms": statistics.median(times), "version": cv2.__version__}))
"""


def contrib_diffusion_ms(contrib_path: str | Path, frame: np.ndarray, repeats: int = 15) -> dict[str, Any]:
    """Median ms of OpenCV contrib's ``cv2.ximgproc.anisotropicDiffusion`` (10 iterations, one thread)
    on ``frame``, in a child process whose ``cv2`` comes from ``contrib_path`` (a folder made by
    ``pip install --target DIR opencv-contrib-python-headless``), so the project's cv2 stays.

    Returns ``{"ms", "version"}``, or ``{"error"}`` saying what to do when the build is not there.
    """
    path = Path(contrib_path)
    if not (path / "cv2").is_dir():
        return {
            "error": f"no OpenCV contrib build at {path}: install one with `pip install --target {path} "
            "opencv-contrib-python-headless` (or `make bench`)"
        }
    with tempfile.TemporaryDirectory(prefix="knots-bench-") as tmp:
        npy = Path(tmp) / "frame.npy"
        np.save(npy, frame)
        env = {**os.environ, "PYTHONPATH": str(path), "OMP_NUM_THREADS": "1"}
        done = subprocess.run(
            [sys.executable, "-c", _CONTRIB_SCRIPT, str(npy), str(repeats)],
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
            check=False,
        )
    try:
        out: dict[str, Any] = json.loads(done.stdout.strip().splitlines()[-1])
    except (IndexError, ValueError):
        return {"error": f"the contrib timing failed: {(done.stderr or done.stdout).strip()[-300:]}"}
    return out


def run_bench(
    params: TransferParams | None = None,
    *,
    pairs: int = 200,
    workers: int | None = None,
    contrib_path: str | Path | None = None,
) -> dict[str, Any]:
    """Median ms per pair on one core, pairs/s on one and on all cores, and per-stage medians.

    With ``contrib_path`` (or ``$KNOTS_CONTRIB_PATH``), also OpenCV contrib's anisotropic diffusion
    (10 iterations, one thread) on the same frame, timed in the same run, and the ratio of the two.
    """
    params = params or preset("default")
    workers = workers or os.cpu_count() or 1
    threads_before = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        frames = bench_pairs()
        _time_pairs(frames, params, 3)
        per_pair, stages = _time_pairs(frames, params, pairs)
    finally:
        cv2.setNumThreads(threads_before)
    median_ms = statistics.median(per_pair)
    context = multiprocessing.get_context("forkserver")
    barrier = context.Barrier(workers)
    with context.Pool(workers, initializer=_bench_init, initargs=(params, barrier)) as pool:
        results = pool.map(_bench_worker, [pairs] * workers, chunksize=1)
    total = sum(r[0] for r in results)
    wall = max(r[2] for r in results) - min(r[1] for r in results)
    single_rate = 1000.0 / median_ms
    all_rate = total / wall
    contrib_path = contrib_path or os.environ.get(CONTRIB_ENV)
    reference: dict[str, Any] = (
        contrib_diffusion_ms(contrib_path, frames[0].image)
        if contrib_path
        else {"error": f"not measured: give --contrib-path DIR or set ${CONTRIB_ENV} (see `make bench`)"}
    )
    if "ms" in reference:
        reference["ratio"] = round(median_ms / reference["ms"], 4)
        reference["ms"] = round(reference["ms"], 3)
    return {
        "anisotropic_diffusion_10": reference,
        "ms_per_pair": round(median_ms, 3),
        "pairs_per_s": round(single_rate, 2),
        "pairs_per_s_all_cores": round(all_rate, 2),
        "speedup_all_cores": round(all_rate / single_rate, 2),
        "workers": workers,
        "frame": {"beams": BENCH_BEAMS, "ranges": BENCH_RANGES, "optical_boxes": 2},
        "pairs_timed": pairs,
        "stages_ms": {name: round(statistics.median(values), 3) for name, values in stages.items()},
        "preset": params.to_dict(),
    }
