"""The record every native reader yields, the reader registry and shared byte-stream helpers.

Every reader streams: it holds one record at a time, never the whole file. A truncated or
corrupt file yields the frames before the damage and then raises :class:`InputError` naming the
byte offset where reading stopped.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Protocol

import numpy as np

from app.core.errors import InputError
from app.core.geometry import SonarGeometry


@dataclass
class SonarFrame:
    """One sonar ping as a polar image in the project's conventions.

    ``image`` is uint8, rows = range (row 0 nearest, at ``range_min_m``; the last row at
    ``range_max_m``: both are row centres), columns = beams in ascending ``bearings_deg``
    (negative = port). ``timestamp_s`` is UTC epoch seconds. ``meta`` holds what is worth keeping
    about the sensor (sound_speed_m_s, frequency_hz, gain, model, ping id, ...).
    """

    image: np.ndarray
    bearings_deg: np.ndarray
    range_min_m: float
    range_max_m: float
    timestamp_s: float
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def n_ranges(self) -> int:
        return int(self.image.shape[0])

    @property
    def n_beams(self) -> int:
        return int(self.image.shape[1])

    def geometry(self) -> SonarGeometry:
        """The polar grid of this frame, for the fan view and the transfer."""
        return SonarGeometry(self.range_min_m, self.range_max_m, self.n_ranges, self.bearings_deg)


class SonarReader(Protocol):
    """A function that streams the frames of one native log."""

    def __call__(self, path: Path, **options: Any) -> Iterator[SonarFrame]: ...


@dataclass(frozen=True)
class ReaderInfo:
    """A registered native format: how to recognise it and how to read it."""

    name: str
    extensions: tuple[str, ...]
    sniff: Callable[[Path, bytes], bool]
    read: SonarReader


_READERS: list[ReaderInfo] = []


def register_reader(info: ReaderInfo) -> None:
    """Add a native format to the list :func:`open_sonar_log` chooses from."""
    _READERS[:] = [r for r in _READERS if r.name != info.name] + [info]


def readers() -> list[ReaderInfo]:
    return list(_READERS)


def _head(path: Path, n: int = 64) -> bytes:
    if path.is_dir():
        return b""
    with path.open("rb") as fh:
        return fh.read(n)


def detect_format(path: Path) -> ReaderInfo | None:
    """The reader for ``path``: by content (magic bytes) first, then by extension."""
    if not path.exists():
        raise InputError("file not found", file=str(path))
    head = _head(path)
    for info in _READERS:
        if info.sniff(path, head):
            return info
    suffix = path.suffix.lower()
    for info in _READERS:
        if suffix in info.extensions:
            return info
    return None


def is_native_sonar_log(path: Path) -> bool:
    """Whether ``path`` is a sonar log one of the readers understands."""
    try:
        return detect_format(path) is not None
    except (InputError, OSError):
        return False


def open_sonar_log(path: Path | str, *, format: str | None = None, **options: Any) -> Iterator[SonarFrame]:
    """Stream the frames of a native sonar log, picking the reader by magic bytes / extension."""
    path = Path(path)
    if format is not None:
        matches = [r for r in _READERS if r.name == format]
        if not matches:
            known = ", ".join(r.name for r in _READERS)
            raise InputError(f"unknown sonar format {format!r}; known formats: {known}", field="format")
        info = matches[0]
    else:
        found = detect_format(path)
        if found is None:
            known = ", ".join(f"{r.name} ({'/'.join(r.extensions)})" for r in _READERS)
            raise InputError(f"not a sonar log this program reads; known formats: {known}", file=str(path))
        info = found
    return info.read(path, **options)


class Truncated(Exception):
    """Raised inside a reader when a record runs past the end of the data."""

    def __init__(self, offset: int, what: str, wanted: int, got: int) -> None:
        self.offset = offset
        super().__init__(f"{what}: needed {wanted} bytes at byte offset {offset}, only {got} left")


class ByteStream:
    """Sequential reads from a binary stream that know their offset and fail loudly when short."""

    def __init__(self, fh: BinaryIO, offset: int = 0) -> None:
        self._fh = fh
        self._pending = b""
        self.offset = offset

    def _raw(self, n: int) -> bytes:
        if self._pending:
            head, self._pending = self._pending[:n], self._pending[n:]
            if len(head) == n:
                return head
            return head + self._fill(n - len(head))
        return self._fill(n)

    def _fill(self, n: int) -> bytes:
        data = self._fh.read(n)
        if len(data) == n or not data:
            return data
        # Some streams (zip members, pipes) return short reads before the end.
        chunks = [data]
        got = len(data)
        while got < n:
            more = self._fh.read(n - got)
            if not more:
                break
            chunks.append(more)
            got += len(more)
        return b"".join(chunks)

    def read(self, n: int, what: str) -> bytes:
        data = self._raw(n)
        if len(data) < n:
            raise Truncated(self.offset, what, n, len(data))
        self.offset += n
        return data

    def read_upto(self, n: int) -> bytes:
        """Up to ``n`` bytes; fewer only at the end of the data."""
        data = self._raw(n)
        self.offset += len(data)
        return data

    def unread(self, data: bytes) -> None:
        """Push bytes back so the next read returns them first."""
        self._pending = data + self._pending
        self.offset -= len(data)

    def at_end(self) -> bool:
        data = self._raw(1)
        if not data:
            return True
        self._pending = data + self._pending
        return False

    def unpack(self, fmt: struct.Struct, what: str) -> tuple[Any, ...]:
        return fmt.unpack(self.read(fmt.size, what))

    def skip(self, n: int, what: str) -> None:
        while n > 0:
            step = min(n, 1 << 20)
            self.read(step, what)
            n -= step


def damaged(file: Path | str, offset: int, message: str, n_frames: int) -> InputError:
    """The error a reader raises when the data stops making sense."""
    name = Path(file).name
    return InputError(
        f"{message} (damaged or truncated at byte offset {offset}; "
        f"the {n_frames} frame(s) before it were read)",
        file=name,
        field=f"offset {offset}",
    )


def to_uint8(values: np.ndarray) -> np.ndarray:
    """Map sonar samples to 8 bits with one fixed rule, the same for every frame of a survey.

    - unsigned integers of N bits keep their top 8 bits (``v >> (N - 8)``): 16-bit 0..65535 ->
      0..255 linearly, so thresholds mean the same on every frame (no per-frame stretching);
    - signed integers: negatives become 0, then the top 8 of the N-1 magnitude bits;
    - floats are taken as 0..1 intensities: ``round(clip(v, 0, 1) * 255)``.
    """
    if values.dtype == np.uint8:
        return values
    kind = values.dtype.kind
    bits = values.dtype.itemsize * 8
    if kind == "u":
        return (values >> (bits - 8)).astype(np.uint8)
    if kind == "i":
        if bits == 8:
            return np.clip(values, 0, None).astype(np.uint8) << 1
        return (np.clip(values, 0, None) >> (bits - 9)).astype(np.uint8)
    if kind == "f":
        clipped = np.clip(np.nan_to_num(values, nan=0.0), 0.0, 1.0)
        return np.rint(clipped * 255.0).astype(np.uint8)
    raise InputError(f"cannot map sonar samples of type {values.dtype} to 8 bits")


def ascending_columns(
    image: np.ndarray, bearings_deg: np.ndarray, *, file: str | Path = "", offset: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Put columns in ascending bearing order (vendors store either order)."""
    bearings = np.asarray(bearings_deg, dtype=np.float64)
    if bearings.size >= 2 and bearings[0] > bearings[-1]:
        bearings = bearings[::-1]
        image = image[:, ::-1]
    if not np.all(np.isfinite(bearings)) or not np.all(np.diff(bearings) > 0):
        raise InputError(
            f"the bearing table is not strictly monotonic (at byte offset {offset})",
            file=Path(file).name if file else None,
            field="bearings",
        )
    return np.ascontiguousarray(image), np.ascontiguousarray(bearings)


def resample_rows(image: np.ndarray, src_ranges_m: np.ndarray, dst_ranges_m: np.ndarray) -> np.ndarray:
    """Linear interpolation of image rows from one (ascending) range axis onto another; 0 outside."""
    src = np.asarray(src_ranges_m, dtype=np.float64)
    pos = np.interp(
        np.asarray(dst_ranges_m, dtype=np.float64),
        src,
        np.arange(src.size, dtype=np.float64),
        left=-1.0,
        right=-1.0,
    )
    return _resample_axis(image, pos, axis=0)


def resample_columns(
    image: np.ndarray, src_bearings_deg: np.ndarray, dst_bearings_deg: np.ndarray
) -> np.ndarray:
    """Linear interpolation of image columns from one (ascending) bearing table onto another; 0 outside."""
    src = np.asarray(src_bearings_deg, dtype=np.float64)
    pos = np.interp(
        np.asarray(dst_bearings_deg, dtype=np.float64),
        src,
        np.arange(src.size, dtype=np.float64),
        left=-1.0,
        right=-1.0,
    )
    return _resample_axis(image, pos, axis=1)


def _resample_axis(image: np.ndarray, pos: np.ndarray, axis: int) -> np.ndarray:
    n = image.shape[axis]
    inside = pos >= 0
    lo = np.clip(np.floor(pos).astype(np.int64), 0, n - 1)
    hi = np.clip(lo + 1, 0, n - 1)
    frac = np.where(inside, pos - lo, 0.0)
    a = np.take(image, lo, axis=axis).astype(np.float32)
    b = np.take(image, hi, axis=axis).astype(np.float32)
    shape = [1, 1]
    shape[axis] = -1
    out = a + (b - a) * frac.reshape(shape).astype(np.float32)
    out *= inside.reshape(shape)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)
