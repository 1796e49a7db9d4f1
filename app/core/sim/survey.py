"""Write a whole simulated survey bundle (frames, timestamps, sensors, labels and ground truth).

Every frame has its own random stream seeded by (seed, kind, index), so the bytes do not depend
on how many processes render them.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import shutil
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from app.core.boxes import Box, to_yolo_line
from app.core.errors import InputError
from app.core.sim import calibration
from app.core.sim.config import CLASS_SIZES_M, CLASSES, SimConfig
from app.core.sim.labels import detect, manual, optical_truth
from app.core.sim.optical import encode_image, render_optical
from app.core.sim.scene import CLUTTER_ID, Scene
from app.core.sim.sensors import (
    calibrated_camera,
    camera_model,
    camera_pose,
    sonar_geometry,
    sonar_pose,
    sonar_spec,
)
from app.core.sim.sonar import render_sonar

EPOCH_S = 1_720_000_000.0
Progress = Callable[[int, int], None]
PNG_FAST = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]

# One random stream per purpose, seeded by (seed, stream, index).
(SEED_SCENE, SEED_TIMES, SEED_SONAR, SEED_OPTICAL, SEED_DETECT, SEED_MANUAL, SEED_CALIB, SEED_CAMERA) = range(
    1, 9
)


@dataclass(frozen=True)
class Timeline:
    sonar_s: np.ndarray
    optical_s: np.ndarray

    @property
    def duration_s(self) -> float:
        return float(max(self.sonar_s[-1], self.optical_s[-1]))


def timeline(config: SimConfig) -> Timeline:
    """Sonar pings at a rate that wanders over 7.5-11 Hz with jitter; camera frames at 20 Hz."""
    rng = np.random.default_rng([config.seed, SEED_TIMES])
    lo, hi = config.sonar_rate_min_hz, config.sonar_rate_max_hz
    # The ping rate follows sound speed and range settings slowly, plus per-ping jitter.
    slow = np.cumsum(rng.normal(0.0, 0.15, config.pairs))
    slow = (slow - slow.min()) / max(float(np.ptp(slow)), 1e-9)
    rate = lo + (hi - lo) * np.clip(0.5 * slow + 0.5 * rng.random(config.pairs), 0.0, 1.0)
    sonar = 0.3 + np.concatenate([[0.0], np.cumsum(1.0 / rate[:-1])])
    n_optical = int(math.ceil((sonar[-1] + 0.3) * config.optical_rate_hz)) + 1
    optical = np.arange(n_optical) / config.optical_rate_hz + rng.normal(0.0, 0.0008, n_optical)
    optical = np.maximum.accumulate(np.maximum(optical, 0.0))
    return Timeline(np.round(sonar, 6), np.round(optical, 6))


def sonar_name(index: int) -> str:
    return f"ping_{index:06d}.png"


def optical_name(index: int, config: SimConfig) -> str:
    return f"frame_{index:06d}.{config.optical_format}"


_WORKER: dict[str, object] = {}


def _scene(config: SimConfig, duration_s: float) -> Scene:
    key = (config, duration_s)
    if _WORKER.get("key") != key:
        _WORKER["key"] = key
        _WORKER["scene"] = Scene(config, duration_s + 1.0, np.random.default_rng([config.seed, SEED_SCENE]))
    return _WORKER["scene"]  # type: ignore[return-value]


def _object_rows(
    sensor: str,
    name: str,
    stamp: float,
    scene: Scene,
    snapshot_objects: tuple,
    pose_origin: np.ndarray,
    pose_rotation: np.ndarray,
    in_truth: set[int],
) -> list[str]:
    rows = []
    for obj in snapshot_objects:
        local = (obj.center - pose_origin) @ pose_rotation
        range_m = float(np.linalg.norm(local))
        bearing = math.degrees(math.atan2(local[0], local[1]))
        elevation = math.degrees(math.asin(max(-1.0, min(1.0, local[2] / max(range_m, 1e-9)))))
        rows.append(
            f"{sensor},{name},{EPOCH_S + stamp:.6f},{obj.object_id},{obj.label},{obj.center[0]:.4f},"
            f"{obj.center[1]:.4f},{obj.center[2]:.4f},{range_m:.4f},{bearing:.3f},{elevation:.3f},"
            f"{int(obj.object_id in in_truth)}"
        )
    return rows


def _render_sonar_chunk(config: SimConfig, times: Timeline, indices: list[int], out: Path) -> list[dict]:
    scene = _scene(config, times.duration_s)
    geometry = sonar_geometry(config)
    results = []
    for index in indices:
        stamp = float(times.sonar_s[index])
        snapshot = scene.at(stamp)
        pose = scene.trajectory.pose(stamp)
        sensor = sonar_pose(config, pose)
        frame = render_sonar(
            snapshot,
            sensor,
            geometry,
            config,
            np.random.default_rng([config.seed, SEED_SONAR, index]),
            scene.bed_value,
        )
        name = sonar_name(index)
        # Speckle hardly compresses: Huffman coding alone is smaller and faster than deflate here.
        ok, data = cv2.imencode(".png", frame.image, PNG_FAST)
        (out / "sonar" / name).write_bytes(data.tobytes())
        labels = {o.object_id: o.label for o in snapshot.objects}
        truth = [Box(*v.box, labels[v.object_id]) for v in frame.views]
        rng = np.random.default_rng([config.seed, SEED_MANUAL, index])
        human = (
            manual(truth, config, geometry.n_beams, geometry.n_ranges, rng)
            if rng.random() < config.manual_fraction
            else None
        )
        results.append(
            {
                "kind": "sonar",
                "index": index,
                "truth": truth,
                "manual": human,
                "objects": _object_rows(
                    "sonar",
                    name,
                    stamp,
                    scene,
                    snapshot.objects,
                    sensor.origin,
                    sensor.rotation,
                    {v.object_id for v in frame.views},
                ),
                "pose": f"{name},{EPOCH_S + stamp:.6f},{pose.position[0]:.4f},{pose.position[1]:.4f},"
                f"{pose.position[2]:.4f},{math.degrees(pose.heading_rad) % 360:.3f}",
            }
        )
    return results


def _render_optical_chunk(config: SimConfig, times: Timeline, indices: list[int], out: Path) -> list[dict]:
    scene = _scene(config, times.duration_s)
    camera = camera_model(config)
    results = []
    for index in indices:
        stamp = float(times.optical_s[index])
        snapshot = scene.at(stamp)
        pose = camera_pose(config, scene.trajectory.pose(stamp))
        image, views = render_optical(
            snapshot,
            pose,
            camera,
            config,
            np.random.default_rng([config.seed, SEED_OPTICAL, index]),
            scene.bed_value,
        )
        name = optical_name(index, config)
        (out / "optical" / name).write_bytes(encode_image(image, config.optical_format))
        labels = {o.object_id: o.label for o in snapshot.objects if o.object_id < CLUTTER_ID}
        truth = optical_truth(views, labels, camera.width, camera.height)
        detected = detect(
            views,
            labels,
            config,
            camera.width,
            camera.height,
            np.random.default_rng([config.seed, SEED_DETECT, index]),
        )
        results.append(
            {
                "kind": "optical",
                "index": index,
                "truth": truth,
                "detected": detected,
                "objects": _object_rows(
                    "optical",
                    name,
                    stamp,
                    scene,
                    snapshot.objects,
                    pose.origin,
                    pose.rotation,
                    {v.object_id for v in views if v.transmittance >= 0.05 and v.pixels >= 6},
                ),
            }
        )
    return results


def _run_task(task: tuple[str, SimConfig, Timeline, list[int], str]) -> list[dict]:
    kind, config, times, indices, out = task
    # Worker processes must not oversubscribe the cores with threaded FFTs or OpenCV.
    cv2.setNumThreads(1)
    if kind == "sonar":
        return _render_sonar_chunk(config, times, indices, Path(out))
    if kind == "calibration":
        return _render_boards(config, indices, Path(out))
    return _render_optical_chunk(config, times, indices, Path(out))


def _render_boards(config: SimConfig, indices: list[int], out: Path) -> list[dict]:
    camera = camera_model(config)
    results = []
    for index in indices:
        image = calibration.render_board(camera, np.random.default_rng([config.seed, SEED_CALIB, index]))
        ok, data = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 3])
        (out / "calibration" / f"board_{index:02d}.png").write_bytes(data.tobytes())
        results.append({"kind": "calibration", "index": index})
    return results


def _tasks(config: SimConfig, times: Timeline, out: Path, chunk: int = 8) -> Iterator[tuple]:
    n_sonar, n_optical = times.sonar_s.size, times.optical_s.size
    # Checkerboards first: they are the slowest frames, so they should not be left for the end.
    for index in range(config.calibration_images):
        yield ("calibration", config, times, [index], str(out))
    sonar_chunks = [list(range(i, min(i + chunk, n_sonar))) for i in range(0, n_sonar, chunk)]
    optical_chunks = [list(range(i, min(i + 2 * chunk, n_optical))) for i in range(0, n_optical, 2 * chunk)]
    for k in range(max(len(sonar_chunks), len(optical_chunks))):
        if k < len(sonar_chunks):
            yield ("sonar", config, times, sonar_chunks[k], str(out))
        if k < len(optical_chunks):
            yield ("optical", config, times, optical_chunks[k], str(out))


def _write_yolo(path: Path, boxes: list[Box], width: int, height: int) -> None:
    path.write_text("".join(to_yolo_line(b, width, height, CLASSES) + "\n" for b in boxes))


def check_output(out_dir: Path) -> None:
    """Refuse an output path that holds anything, so no survey is ever overwritten."""
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise InputError(
            "already exists and is not an empty folder; choose a new output folder", file=str(out_dir)
        )


def simulate_survey(out_dir: Path, config: SimConfig, *, progress: Progress | None = None) -> Path:
    """Simulate a survey into ``out_dir`` (created; must not hold files) and return its path."""
    config.validate()
    out_dir = Path(out_dir)
    check_output(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = out_dir.parent / f".{out_dir.name}.partial-{os.getpid()}"
    if staging.exists():
        shutil.rmtree(staging)
    try:
        _simulate_into(staging, config, progress)
        if out_dir.exists():
            out_dir.rmdir()
        staging.rename(out_dir)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return out_dir


def _simulate_into(out: Path, config: SimConfig, progress: Progress | None) -> None:
    for sub in (
        "optical",
        "sonar",
        "labels/optical",
        "labels/sonar",
        "truth/sonar",
        "truth/optical",
        "calibration",
    ):
        (out / sub).mkdir(parents=True, exist_ok=True)
    times = timeline(config)
    camera = camera_model(config)
    spec = sonar_spec(config)
    survey = {
        "name": config.name,
        "classes": list(CLASSES),
        "class_sizes_m": {name: CLASS_SIZES_M[name] for name in CLASSES},
        "simulator": config.to_json(),
    }
    (out / "survey.json").write_text(json.dumps(survey, indent=2) + "\n")
    # camera.json is what a calibration in the field would give; the true lens is kept as truth.
    written = calibrated_camera(
        camera, config.calibration_error, np.random.default_rng([config.seed, SEED_CAMERA])
    )
    (out / "camera.json").write_text(json.dumps(written.to_json(), indent=2) + "\n")
    (out / "truth" / "camera.json").write_text(json.dumps(camera.to_json(), indent=2) + "\n")
    (out / "sonar.json").write_text(json.dumps(spec.to_json()) + "\n")

    total = times.sonar_s.size + times.optical_s.size + config.calibration_images
    done = 0
    if progress:
        progress(done, total)
    results: dict[tuple[str, int], dict] = {}
    tasks = list(_tasks(config, times, out))
    workers = config.workers or os.cpu_count() or 1
    workers = max(1, min(workers, len(tasks)))
    if workers == 1:
        iterator: Iterator[list[dict]] = map(_run_task, tasks)
        pool = None
    else:
        # Not "fork": forking a process whose OpenCV thread pool has run can deadlock the children.
        method = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
        pool = multiprocessing.get_context(method).Pool(workers)
        iterator = pool.imap_unordered(_run_task, tasks)
    try:
        for chunk in iterator:
            for item in chunk:
                results[(item["kind"], item["index"])] = item
            done += len(chunk)
            if progress:
                progress(done, total)
    finally:
        if pool is not None:
            pool.terminate()
            pool.join()

    geometry = spec.geometry()
    sonar_lines = ["file,timestamp"]
    pose_lines = ["file,timestamp,x_m,y_m,z_m,heading_deg"]
    object_lines = [
        "sensor,file,timestamp,object_id,class,x_m,y_m,z_m,range_m,bearing_deg,elevation_deg,in_truth"
    ]
    for index in range(times.sonar_s.size):
        item = results[("sonar", index)]
        name = sonar_name(index)
        stem = Path(name).stem
        sonar_lines.append(f"{name},{EPOCH_S + times.sonar_s[index]:.6f}")
        pose_lines.append(item["pose"])
        object_lines += item["objects"]
        _write_yolo(
            out / "truth" / "sonar" / f"{stem}.txt", item["truth"], geometry.n_beams, geometry.n_ranges
        )
        if item["manual"] is not None:
            _write_yolo(
                out / "labels" / "sonar" / f"{stem}.txt", item["manual"], geometry.n_beams, geometry.n_ranges
            )
    optical_lines = ["file,timestamp"]
    for index in range(times.optical_s.size):
        item = results[("optical", index)]
        name = optical_name(index, config)
        stem = Path(name).stem
        optical_lines.append(f"{name},{EPOCH_S + times.optical_s[index]:.6f}")
        object_lines += item["objects"]
        _write_yolo(out / "truth" / "optical" / f"{stem}.txt", item["truth"], camera.width, camera.height)
        _write_yolo(out / "labels" / "optical" / f"{stem}.txt", item["detected"], camera.width, camera.height)
    (out / "sonar" / "frames.csv").write_text("\n".join(sonar_lines) + "\n")
    (out / "optical" / "frames.csv").write_text("\n".join(optical_lines) + "\n")
    (out / "truth" / "objects.csv").write_text("\n".join(object_lines) + "\n")
    (out / "truth" / "trajectory.csv").write_text("\n".join(pose_lines) + "\n")

    (out / "calibration" / "board.json").write_text(json.dumps(calibration.board_json()) + "\n")
