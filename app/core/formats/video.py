"""Optical video (.mp4, .avi, ... through OpenCV), streamed frame by frame with timestamps.

Timestamps come from a per-frame CSV (one UTC second value per frame, in order) or from a start
time and frame rate (frame i at ``start_time_s + i / fps``; the video's own rate when fps is not given).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from app.core.errors import InputError, ProblemList

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".m4v")


@dataclass
class VideoFrame:
    index: int
    timestamp_s: float
    image: np.ndarray  # BGR uint8


def _capture(path: Path) -> cv2.VideoCapture:
    if not path.is_file():
        raise InputError("video not found", file=path.name)
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        capture.release()
        raise InputError(
            "cannot open the video (unknown codec, or the file is damaged or cut short)", file=path.name
        )
    return capture


def video_info(path: Path) -> dict[str, Any]:
    """Size, frame rate, frame count (as the container states it) and codec of a video."""
    capture = _capture(Path(path))
    try:
        fourcc = int(capture.get(cv2.CAP_PROP_FOURCC))
        return {
            "width": int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)),
            "height": int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)),
            "fps": float(capture.get(cv2.CAP_PROP_FPS)),
            "frame_count": int(capture.get(cv2.CAP_PROP_FRAME_COUNT)),
            "codec": "".join(chr((fourcc >> (8 * i)) & 0xFF) for i in range(4)).strip("\x00") or None,
        }
    finally:
        capture.release()


def read_timestamps_csv(path: Path, *, name: str | None = None) -> list[float]:
    """Per-frame timestamps: a ``timestamp`` column (optionally with ``frame``), or one number per line."""
    rel = name or path.name
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read the timestamps ({exc})", file=rel) from None
    rows = [row for row in csv.reader(io.StringIO(text)) if row and any(c.strip() for c in row)]
    if not rows:
        raise InputError("lists no timestamps", file=rel)
    column, start = 0, 0
    header = [c.strip().lower() for c in rows[0]]
    if "timestamp" in header:
        column, start = header.index("timestamp"), 1
    problems = ProblemList()
    values: list[float] = []
    for line_no, row in enumerate(rows[start:], start=start + 1):
        cell = row[column].strip() if column < len(row) else ""
        try:
            value = float(cell)
        except ValueError:
            problems.add(
                f"timestamp {cell!r} is not a number (UTC seconds)", file=rel, line=line_no, field="timestamp"
            )
            continue
        if not math.isfinite(value):
            problems.add(f"timestamp {cell!r} is not finite", file=rel, line=line_no, field="timestamp")
            continue
        if values and value < values[-1]:
            problems.add(f"timestamp {cell} goes back in time", file=rel, line=line_no, field="timestamp")
        values.append(value)
    problems.raise_if_any()
    return values


def read_video(
    path: Path,
    *,
    timestamps: Sequence[float] | None = None,
    start_time_s: float | None = None,
    fps: float | None = None,
    timestamps_name: str = "timestamps",
) -> Iterator[VideoFrame]:
    """Stream the frames of a video with their UTC timestamps."""
    path = Path(path)
    if timestamps is None and start_time_s is None:
        raise InputError(
            "a video needs its timing: a per-frame timestamp CSV, or a start time (and frame rate)",
            file=path.name,
            field="start_time_s",
        )
    capture = _capture(path)
    try:
        rate = fps if fps is not None else float(capture.get(cv2.CAP_PROP_FPS))
        if timestamps is None and not (rate and math.isfinite(rate) and rate > 0):
            raise InputError(
                "the video does not state its frame rate; give 'fps'", file=path.name, field="fps"
            )
        index = 0
        while True:
            ok, image = capture.read()
            if not ok:
                break
            if timestamps is not None:
                if index >= len(timestamps):
                    raise InputError(
                        f"the video has more frames than the {len(timestamps)} timestamps listed",
                        file=timestamps_name,
                    )
                stamp = float(timestamps[index])
            else:
                stamp = float(start_time_s) + index / rate  # type: ignore[arg-type]
            yield VideoFrame(index, stamp, image)
            index += 1
        if index == 0:
            raise InputError("the video holds no readable frame", file=path.name)
        if timestamps is not None and index != len(timestamps):
            raise InputError(
                f"lists {len(timestamps)} timestamps but the video has {index} frames", file=timestamps_name
            )
    finally:
        capture.release()
