"""Turn native recordings in a bundle into the PNG/JPEG frames + frames.csv layout.

One mechanism serves ingest (through ``load_bundle``) and ``knots convert``:

- ``sonar/`` holding native logs (and no ``sonar/frames.csv``): every log is read in name order
  and written as ``sonar/<log stem>_<n>.png`` with ``sonar/frames.csv`` and ``sonar.json``.
  The bearing table and range axis of the first frame define the bundle's grid; a later frame
  whose grid differs (a range or sector change mid-recording) is resampled onto it (linear
  interpolation, zero outside its coverage) and counted in ``sensor.json``.
- ``optical/`` holding a video (and no ``optical/frames.csv``): frames become
  ``optical/<video stem>_<n>.jpg`` with timestamps from ``optical/timestamps.csv`` or
  ``optical/video.json`` (``{"start_time_s": .., "fps": ..}``).
- A ROS bag in ``sonar/`` with a single camera topic also fills ``optical/`` when it is empty.

A log damaged part-way keeps the frames before the damage; the error goes to ``sensor.json``
under ``warnings``. Files are written under a temporary name and moved into place at the end, so
a failure leaves the bundle as it was.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from app.core.errors import InputError
from app.core.formats.base import SonarFrame, detect_format, open_sonar_log, resample_columns, resample_rows
from app.core.formats.video import VIDEO_SUFFIXES, read_timestamps_csv, read_video, video_info
from app.core.geometry import read_json

Progress = Callable[[str, int, int | None], None]
# Per-ping fields that say nothing about the survey as a whole.
PER_PING_META = {
    "ping_id",
    "ping_index",
    "frame_index",
    "row_gains",
    "message_index",
    "pitch_deg",
    "roll_deg",
    "heading_deg",
    "depth_m",
    "latitude_deg",
    "longitude_deg",
    "temperature_c",
    "pressure",
}
GRID_TOLERANCE_DEG = 1e-6
GRID_TOLERANCE_M = 1e-6


def native_sonar_logs(sonar_dir: Path) -> list[Path]:
    """Native sonar logs (files, or ROS 2 bag folders) directly inside ``sonar_dir``."""
    if not sonar_dir.is_dir():
        return []
    found = []
    for entry in sorted(sonar_dir.iterdir()):
        if entry.name.startswith(".") or entry.name == "frames.csv":
            continue
        if entry.is_file() and entry.suffix.lower() in (
            ".png",
            ".jpg",
            ".jpeg",
            ".bmp",
            ".tif",
            ".tiff",
            ".csv",
            ".json",
            ".txt",
            ".cfg",
        ):
            continue
        try:
            if detect_format(entry) is not None:
                found.append(entry)
        except (InputError, OSError):
            continue
    return found


def videos(optical_dir: Path) -> list[Path]:
    """Video files directly inside ``optical_dir``."""
    if not optical_dir.is_dir():
        return []
    return sorted(p for p in optical_dir.iterdir() if p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES)


def has_native_sources(bundle_dir: Path) -> bool:
    """Whether the bundle needs :func:`expand_native_sources` before it can be loaded."""
    bundle_dir = Path(bundle_dir)
    sonar_native = not (bundle_dir / "sonar" / "frames.csv").exists() and bool(
        native_sonar_logs(bundle_dir / "sonar")
    )
    optical_video = not (bundle_dir / "optical" / "frames.csv").exists() and bool(
        videos(bundle_dir / "optical")
    )
    return sonar_native or optical_video


class _Staging:
    """Files written under a hidden folder, moved into their final folder only on success."""

    def __init__(self, final_dir: Path) -> None:
        final_dir.mkdir(parents=True, exist_ok=True)
        self.final_dir = final_dir
        self.dir = Path(tempfile.mkdtemp(prefix=".converting-", dir=final_dir))

    def commit(self) -> None:
        for entry in sorted(self.dir.iterdir()):
            os.replace(entry, self.final_dir / entry.name)
        self.dir.rmdir()

    def abort(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)


def remove_converted_frames(folder: Path) -> None:
    """Delete the frames a previous conversion listed in ``folder/frames.csv``, and the list."""
    listing = folder / "frames.csv"
    with listing.open(encoding="utf-8") as fh:
        for row in csv.DictReader(fh):
            name = (row.get("file") or "").strip()
            target = (folder / name).resolve()
            if name and target.parent == folder.resolve() and target.is_file():
                target.unlink()
    listing.unlink()


def _write_frames_csv(path: Path, rows: Iterable[tuple[str, float]]) -> None:
    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow(["file", "timestamp"])
        for name, stamp in rows:
            writer.writerow([name, repr(float(stamp))])


def _summary_meta(meta: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in meta.items() if k not in PER_PING_META}


class _GridFitter:
    """Brings every frame onto the first frame's bearing table and range axis."""

    def __init__(self, first: SonarFrame) -> None:
        self.bearings_deg = first.bearings_deg.copy()
        self.range_min_m = first.range_min_m
        self.range_max_m = first.range_max_m
        self.n_ranges = first.n_ranges
        self.resampled = 0

    def fit(self, frame: SonarFrame) -> np.ndarray:
        same_beams = frame.bearings_deg.shape == self.bearings_deg.shape and np.allclose(
            frame.bearings_deg, self.bearings_deg, rtol=0, atol=GRID_TOLERANCE_DEG
        )
        same_ranges = (
            frame.n_ranges == self.n_ranges
            and math.isclose(frame.range_min_m, self.range_min_m, abs_tol=GRID_TOLERANCE_M)
            and math.isclose(frame.range_max_m, self.range_max_m, abs_tol=GRID_TOLERANCE_M)
        )
        if same_beams and same_ranges:
            return frame.image
        self.resampled += 1
        image = frame.image
        if not same_ranges:
            src = np.linspace(frame.range_min_m, frame.range_max_m, frame.n_ranges)
            dst = np.linspace(self.range_min_m, self.range_max_m, self.n_ranges)
            image = resample_rows(image, src, dst)
        if not same_beams:
            image = resample_columns(image, frame.bearings_deg, self.bearings_deg)
        return image

    def sonar_json(self) -> dict[str, Any]:
        return {
            "range_min_m": float(self.range_min_m),
            "range_max_m": float(self.range_max_m),
            "n_ranges": int(self.n_ranges),
            "bearings_deg": [round(float(b), 9) for b in self.bearings_deg],
        }


def convert_sonar_logs(
    logs: list[Path],
    sonar_dir: Path,
    *,
    timezone: str | None = None,
    topic: str | None = None,
    format: str | None = None,
    progress: Progress | None = None,
    png_compression: int = 1,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Write the frames of ``logs`` into ``sonar_dir`` (PNGs + frames.csv).

    Returns (sonar.json contents, sensor metadata). Raises InputError if no frame can be read.
    """
    staging = _Staging(sonar_dir)
    rows: list[tuple[str, float]] = []
    fitter: _GridFitter | None = None
    warnings: list[str] = []
    formats: list[str] = []
    first_meta: dict[str, Any] = {}
    sound_speeds: list[float] = []
    params = [cv2.IMWRITE_PNG_COMPRESSION, png_compression]
    try:
        for log in logs:
            count = 0
            frames = open_sonar_log(log, format=format, timezone=timezone, topic=topic)
            try:
                for frame in frames:
                    if fitter is None:
                        fitter = _GridFitter(frame)
                        first_meta = _summary_meta(frame.meta)
                    image = fitter.fit(frame)
                    name = f"{log.stem}_{count:06d}.png"
                    if not cv2.imwrite(str(staging.dir / name), image, params):
                        raise InputError("could not write a frame image", file=str(sonar_dir / name))
                    rows.append((name, frame.timestamp_s))
                    formats.append(str(frame.meta.get("format", "")))
                    if "sound_speed_m_s" in frame.meta:
                        sound_speeds.append(float(frame.meta["sound_speed_m_s"]))
                    count += 1
                    if progress is not None:
                        progress(f"sonar {log.name}", len(rows), None)
            except InputError as exc:
                if count == 0 and not rows:
                    raise
                warnings.append(f"{log.name}: {exc} (kept the {count} frame(s) before it)")
        if fitter is None:
            raise InputError("the sonar logs hold no image frames", file=", ".join(p.name for p in logs))
        _write_frames_csv(staging.dir / "frames.csv", rows)
        staging.commit()
    except BaseException:
        staging.abort()
        raise
    stamps = [t for _, t in rows]
    sensor = {
        "sources": [f"sonar/{p.name}" if p.parent == sonar_dir else str(p) for p in logs],
        "format": formats[0] if formats else None,
        "model": first_meta.get("model"),
        "n_frames": len(rows),
        "first_timestamp_s": min(stamps),
        "last_timestamp_s": max(stamps),
        # Only Gemini logs record local time; the other formats are UTC already.
        "timezone": (timezone or "UTC") if formats and formats[0] in ("glf", "ecd") else None,
        "n_beams": int(fitter.bearings_deg.size),
        "n_ranges": fitter.n_ranges,
        "range_min_m": fitter.range_min_m,
        "range_max_m": fitter.range_max_m,
        "bearing_min_deg": float(fitter.bearings_deg[0]),
        "bearing_max_deg": float(fitter.bearings_deg[-1]),
        "bearings_uniform": bool(
            np.allclose(
                np.diff(fitter.bearings_deg), np.diff(fitter.bearings_deg).mean(), rtol=1e-3, atol=1e-6
            )
        ),
        "resampled_frames": fitter.resampled,
        "sound_speed_m_s": float(np.median(sound_speeds)) if sound_speeds else None,
        "meta": first_meta,
        "warnings": warnings,
    }
    return fitter.sonar_json(), sensor


def convert_video(
    video: Path,
    optical_dir: Path,
    *,
    timestamps: list[float] | None = None,
    start_time_s: float | None = None,
    fps: float | None = None,
    timestamps_name: str = "timestamps",
    progress: Progress | None = None,
    jpeg_quality: int = 95,
) -> dict[str, Any]:
    """Write the frames of a video into ``optical_dir`` (JPEGs + frames.csv); returns its metadata."""
    info = video_info(video)
    staging = _Staging(optical_dir)
    rows: list[tuple[str, float]] = []
    params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality]
    total = info["frame_count"] if info["frame_count"] > 0 else None
    try:
        for frame in read_video(
            video, timestamps=timestamps, start_time_s=start_time_s, fps=fps, timestamps_name=timestamps_name
        ):
            name = f"{video.stem}_{frame.index:06d}.jpg"
            if not cv2.imwrite(str(staging.dir / name), frame.image, params):
                raise InputError("could not write a frame image", file=str(optical_dir / name))
            rows.append((name, frame.timestamp_s))
            if progress is not None:
                progress(f"optical {video.name}", len(rows), total)
        _write_frames_csv(staging.dir / "frames.csv", rows)
        staging.commit()
    except BaseException:
        staging.abort()
        raise
    return {
        "source": f"optical/{video.name}" if video.parent == optical_dir else str(video),
        "format": "video",
        "n_frames": len(rows),
        "width": info["width"],
        "height": info["height"],
        "fps": fps or info["fps"],
        "codec": info["codec"],
        "first_timestamp_s": rows[0][1],
        "last_timestamp_s": rows[-1][1],
        "timing": "timestamps.csv" if timestamps is not None else "start_time_s + index / fps",
    }


def convert_bag_camera(
    bag: Path,
    optical_dir: Path,
    *,
    topic: str | None = None,
    progress: Progress | None = None,
    jpeg_quality: int = 95,
) -> dict[str, Any]:
    """Write a bag's camera topic into ``optical_dir`` (JPEGs + frames.csv)."""
    from app.core.formats.rosbag import iter_bag_images

    staging = _Staging(optical_dir)
    rows: list[tuple[str, float]] = []
    size: tuple[int, int] = (0, 0)
    try:
        for index, (stamp, image) in enumerate(iter_bag_images(bag, topic=topic)):
            name = f"{bag.stem}_{index:06d}.jpg"
            if not cv2.imwrite(str(staging.dir / name), image, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality]):
                raise InputError("could not write a frame image", file=str(optical_dir / name))
            rows.append((name, stamp))
            size = (int(image.shape[1]), int(image.shape[0]))
            if progress is not None:
                progress(f"optical {bag.name}", len(rows), None)
        if not rows:
            raise InputError("the camera topic holds no image", file=bag.name, field="topic")
        _write_frames_csv(staging.dir / "frames.csv", rows)
        staging.commit()
    except BaseException:
        staging.abort()
        raise
    return {
        "source": str(bag.name),
        "format": "rosbag",
        "topic": topic,
        "n_frames": len(rows),
        "width": size[0],
        "height": size[1],
        "first_timestamp_s": rows[0][1],
        "last_timestamp_s": rows[-1][1],
    }


def _video_timing(optical_dir: Path) -> dict[str, Any]:
    sidecar = optical_dir / "timestamps.csv"
    if sidecar.is_file():
        return {
            "timestamps": read_timestamps_csv(sidecar, name="optical/timestamps.csv"),
            "timestamps_name": "optical/timestamps.csv",
        }
    settings = optical_dir / "video.json"
    if settings.is_file():
        data = read_json(settings)
        if not isinstance(data, dict):
            raise InputError("expected a JSON object", file="optical/video.json")
        start = data.get("start_time_s")
        fps = data.get("fps")
        if isinstance(start, bool) or not isinstance(start, int | float) or not math.isfinite(start):
            raise InputError(
                f"'start_time_s' must be UTC seconds, got {start!r}",
                file="optical/video.json",
                field="start_time_s",
            )
        if fps is not None and (isinstance(fps, bool) or not isinstance(fps, int | float) or not fps > 0):
            raise InputError(
                f"'fps' must be a positive number, got {fps!r}", file="optical/video.json", field="fps"
            )
        return {"start_time_s": float(start), "fps": float(fps) if fps is not None else None}
    raise InputError(
        "the video needs its timing: add optical/timestamps.csv (one UTC timestamp per frame) or "
        'optical/video.json ({"start_time_s": .., "fps": ..})',
        file="optical/frames.csv",
    )


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def _survey_timezone(bundle_dir: Path) -> str | None:
    survey = bundle_dir / "survey.json"
    if not survey.is_file():
        return None
    try:
        data = read_json(survey)
    except InputError:
        return None  # load_bundle reports a malformed survey.json itself
    value = data.get("timezone") if isinstance(data, dict) else None
    return value if isinstance(value, str) else None


def expand_native_sources(
    bundle_dir: Path, *, timezone: str | None = None, progress: Progress | None = None
) -> dict[str, Any]:
    """Convert a bundle's native sonar logs and optical video in place (see the module docstring).

    ``timezone`` is the recording PC's zone for Gemini logs (default: survey.json's "timezone",
    else UTC). Returns the sensor metadata, also written to ``sensor.json``; {} when nothing needed
    converting. Call it on a staging copy: it writes into ``bundle_dir``.
    """
    bundle_dir = Path(bundle_dir)
    sonar_dir, optical_dir = bundle_dir / "sonar", bundle_dir / "optical"
    tz = timezone or _survey_timezone(bundle_dir)
    sensor: dict[str, Any] = {}
    logs = native_sonar_logs(sonar_dir) if not (sonar_dir / "frames.csv").exists() else []
    if logs:
        spec, sensor["sonar"] = convert_sonar_logs(logs, sonar_dir, timezone=tz, progress=progress)
        existing = bundle_dir / "sonar.json"
        if existing.is_file():
            try:
                old = read_json(existing)
            except InputError:
                old = {}
            # The mounting offset is the user's; the grid comes from the log.
            if isinstance(old, dict) and "yaw_offset_deg" in old:
                spec["yaw_offset_deg"] = old["yaw_offset_deg"]
        _write_json(existing, spec)
    if not (optical_dir / "frames.csv").exists():
        found = videos(optical_dir)
        if found:
            if len(found) > 1:
                raise InputError(
                    f"optical/ holds several videos ({', '.join(p.name for p in found)}); keep one",
                    file="optical",
                )
            sensor["optical"] = convert_video(
                found[0], optical_dir, progress=progress, **_video_timing(optical_dir)
            )
        else:
            bags = [p for p in logs if detect_format(p) is not None and detect_format(p).name == "rosbag"]  # type: ignore[union-attr]
            if len(bags) == 1:
                from app.core.formats.rosbag import IMAGE_TYPES, bag_topics

                cameras = [t for t, kind in bag_topics(bags[0]).items() if kind in IMAGE_TYPES]
                if len(cameras) == 1:
                    sensor["optical"] = convert_bag_camera(
                        bags[0], optical_dir, topic=cameras[0], progress=progress
                    )
    if sensor:
        path = bundle_dir / "sensor.json"
        merged: dict[str, Any] = {}
        if path.is_file():
            try:
                previous = read_json(path)
                merged = previous if isinstance(previous, dict) else {}
            except InputError:
                merged = {}
        merged.update(sensor)
        _write_json(path, merged)
    return sensor


def stage_native_bundle(
    root: Path, *, timezone: str | None = None, progress: Progress | None = None
) -> tuple[tempfile.TemporaryDirectory[str], Path]:
    """Copy a bundle folder that holds native sources into a temporary folder and expand it there.

    The user's folder is never written. Native logs and videos are not copied: they are read from
    where they are. The caller keeps the returned TemporaryDirectory alive while it uses the copy.
    """
    root = Path(root)
    tmp = tempfile.TemporaryDirectory(prefix="knots-native-")
    staged = Path(tmp.name) / root.name
    sources = {p.resolve() for p in native_sonar_logs(root / "sonar") + videos(root / "optical")}
    try:

        def skip(folder: str, names: list[str]) -> list[str]:
            return [n for n in names if (Path(folder) / n).resolve() in sources]

        shutil.copytree(root, staged, ignore=skip, symlinks=False)
        links = []
        for source in sources:
            link = staged / source.relative_to(root.resolve())
            link.symlink_to(source, target_is_directory=source.is_dir())
            links.append(link)
        try:
            expand_native_sources(staged, timezone=timezone, progress=progress)
        finally:
            for link in links:
                link.unlink(missing_ok=True)
    except BaseException:
        tmp.cleanup()
        raise
    return tmp, staged
