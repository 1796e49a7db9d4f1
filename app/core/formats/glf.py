"""Tritech Gemini ``.glf`` logs (Genesis): a zip holding a ``.dat`` stream of zlib image records.

Written from the record layout in docs/formats.md ("Native recordings"). The reader streams the
``.dat`` member record by record. A zip without its central directory (a copy cut short) is read
through its local header, so the frames before the cut still come out.
"""

from __future__ import annotations

import contextlib
import re
import struct
import types
import zipfile
import zlib
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta, tzinfo
from pathlib import Path
from typing import Any, BinaryIO
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

import numpy as np

from app.core.errors import InputError
from app.core.formats.base import ByteStream, ReaderInfo, SonarFrame, Truncated, damaged, register_reader

fast_zlib: types.ModuleType
try:  # ISA-L inflates the image records about twice as fast as zlib; same format.
    from isal import isal_zlib as fast_zlib
except ImportError:  # pragma: no cover - isal is a dependency, but the reader works without it
    fast_zlib = zlib

# Corrupt data inside a record, whichever library inflates it.
READ_ERRORS: tuple[type[Exception], ...] = (
    zlib.error,
    fast_zlib.error,
    zipfile.BadZipFile,
    EOFError,
    OSError,
)

CI_HEADER = struct.Struct("<cBIdBHHH")  # '*', version, length, time, dataType, deviceId, nodeId, spare
IMAGE_HEAD = struct.Struct(
    "<HHHIIHII"
)  # type, 0xEFEF, imageVersion, start/endRange, rangeComp, start/endBearing
IMAGE_TAIL = struct.Struct("<IIfdHfhBBBBH")  # stateFlags .. spare, 0xDEDE
GLF_EPOCH = datetime(1980, 1, 1)
# The start of an image record: '*', 13 bytes, dataType 0, 6 bytes, record type 1, 0xEFEF.
IMAGE_RECORD_START = re.compile(rb"\*.{13}\x00.{6}\x01\x00\xef\xef", re.DOTALL)

PLATFORMS = {
    0: "none",
    1: "Gemini 720is",
    2: "Gemini 720ik",
    3: "Micron Gemini 720im",
    4: "Gemini 1200ik",
    5: "Gemini 720ik 360 sector 1",
    6: "Gemini 720ik 360 sector 2",
    7: "Gemini 720ik 360 sector 3",
    8: "Gemini 1200ik NBI",
    9: "Gemini 1200id",
    10: "Micron Gemini 1200d",
}
COMPRESSION_ZLIB, COMPRESSION_NONE, COMPRESSION_H264 = 0, 1, 2


def resolve_timezone(name: str | None) -> tzinfo:
    """The recording PC's time zone (Gemini logs local time); None means UTC."""
    if name is None or name.upper() in ("UTC", "Z"):
        return UTC
    try:
        return ZoneInfo(name)
    except (ZoneInfoNotFoundError, ValueError):
        raise InputError(
            f"unknown time zone {name!r}; use an IANA name such as 'Europe/London'", field="timezone"
        ) from None


def glf_time_to_utc(seconds: float, tz: tzinfo) -> float:
    """1980-epoch local seconds to UTC epoch seconds (ambiguous DST hours take the first)."""
    local = GLF_EPOCH + timedelta(seconds=seconds)
    return local.replace(tzinfo=tz).timestamp()


class _InflateStream:
    """Streams one zip member's data from the file position on (ISA-L inflate when present).

    Used for every .glf: with the central directory the size and CRC are known and checked; for
    zips cut short (no central directory) it reads until the data stops.
    """

    def __init__(self, fh: BinaryIO, method: int, size: int, crc: int | None = None) -> None:
        self._fh = fh
        self._inflater = fast_zlib.decompressobj(-15) if method == zipfile.ZIP_DEFLATED else None
        self._left = size if size > 0 else None
        self._buf = bytearray()
        self._eof = False
        self._crc_expected = crc
        self._crc = 0

    def read(self, n: int = -1) -> bytes:
        while (n < 0 or len(self._buf) < n) and not self._eof:
            want = 1 << 18 if self._left is None else min(1 << 18, self._left)
            chunk = self._fh.read(want) if want > 0 else b""
            if self._left is not None:
                self._left -= len(chunk)
            if not chunk:
                self._eof = True
                if self._inflater is not None:
                    self._take(self._inflater.flush())
                if self._crc_expected is not None and self._left == 0 and self._crc != self._crc_expected:
                    raise zipfile.BadZipFile("CRC check of the .dat member failed: the archive is corrupt")
                break
            if self._inflater is None:
                self._take(chunk)
            else:
                self._take(self._inflater.decompress(chunk))
                if self._inflater.eof:
                    self._left = 0 if self._left is not None else None
        if n < 0:
            n = len(self._buf)
        out = bytes(self._buf[:n])
        del self._buf[:n]
        return out

    def _take(self, data: bytes) -> None:
        if self._crc_expected is not None:
            self._crc = fast_zlib.crc32(data, self._crc)
        self._buf += data


LOCAL_HEADER = struct.Struct("<4sHHHHHIIIHH")


@contextlib.contextmanager
def open_dat_stream(path: Path) -> Iterator[BinaryIO]:
    """The ``.dat`` record stream of a ``.glf`` (or a bare ``.dat`` file)."""
    with path.open("rb") as raw:
        magic = raw.read(4)
        raw.seek(0)
        if magic[:1] == b"*":
            yield raw
            return
        if magic != b"PK\x03\x04":
            raise InputError(
                "not a Gemini log: neither a zip archive nor a .dat record stream",
                file=path.name,
                field="offset 0",
            )
        try:
            archive = zipfile.ZipFile(raw)
        except zipfile.BadZipFile:
            archive = None
        if archive is not None:
            with archive:
                infos = [i for i in archive.infolist() if i.filename.lower().endswith(".dat")]
                if not infos:
                    raise InputError("the .glf archive holds no .dat member", file=path.name)
                info = infos[0]
            if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
                raise InputError(
                    f"zip compression method {info.compress_type} is not supported", file=path.name
                )
            raw.seek(info.header_offset)
            head = raw.read(LOCAL_HEADER.size)
            if len(head) < LOCAL_HEADER.size or head[:4] != b"PK\x03\x04":
                raise InputError(
                    "the .glf archive is damaged: bad local header of the .dat member",
                    file=path.name,
                    field=f"offset {info.header_offset}",
                )
            name_len, extra_len = LOCAL_HEADER.unpack(head)[-2:]
            raw.seek(info.header_offset + LOCAL_HEADER.size + name_len + extra_len)
            yield _InflateStream(raw, info.compress_type, info.compress_size, info.CRC)  # type: ignore[misc]
            return
        # No central directory: walk the local headers from the start.
        raw.seek(0)
        while True:
            head = raw.read(LOCAL_HEADER.size)
            if len(head) < LOCAL_HEADER.size or head[:4] != b"PK\x03\x04":
                raise InputError(
                    "the .glf archive is damaged and no .dat member could be found",
                    file=path.name,
                    field=f"offset {raw.tell() - len(head)}",
                )
            _, _, flags, method, _, _, _, csize, _, name_len, extra_len = LOCAL_HEADER.unpack(head)
            name = raw.read(name_len).decode("utf-8", "replace")
            raw.read(extra_len)
            if name.lower().endswith(".dat"):
                if method not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
                    raise InputError(f"zip compression method {method} is not supported", file=path.name)
                yield _InflateStream(raw, method, 0 if flags & 0x08 else csize)  # type: ignore[misc]
                return
            if flags & 0x08 and csize == 0:
                raise InputError("the .glf archive is damaged before its .dat member", file=path.name)
            raw.seek(csize, 1)


def _skip_to_next_image(stream: ByteStream) -> bool:
    """Move to the next image record; False at the end of the data.

    Only image records are needed and the CI header's length field is unreliable, so other
    records (status, serial, ...) are skipped by finding the next image record's signature.
    """
    tail = b""
    while True:
        chunk = stream.read_upto(1 << 16)
        if not chunk:
            return False
        window = tail + chunk
        match = IMAGE_RECORD_START.search(window)
        if match:
            stream.unread(window[match.start() :])
            return True
        tail = window[-24:]  # the signature is 25 bytes long


def read_glf(path: Path, *, timezone: str | None = None, **_: Any) -> Iterator[SonarFrame]:
    """Stream the image records of a Gemini ``.glf`` / ``.dat`` log as frames.

    ``timezone`` is the recording PC's IANA time zone (Gemini logs local time); default UTC.
    """
    path = Path(path)
    tz = resolve_timezone(timezone)
    n_frames = 0
    with open_dat_stream(path) as fh:
        stream = ByteStream(fh)
        while True:
            try:
                frame = _next_frame(stream, tz, n_frames, path)
            except Truncated as exc:
                raise damaged(
                    path, exc.offset, f"record {n_frames + 1} is cut short: {exc}", n_frames
                ) from None
            except READ_ERRORS as exc:
                raise damaged(
                    path, stream.offset, f"record {n_frames + 1} is corrupt: {exc}", n_frames
                ) from None
            if frame is None:
                return
            n_frames += 1
            yield frame


def _next_frame(stream: ByteStream, tz: tzinfo, index: int, path: Path) -> SonarFrame | None:
    while True:
        start = stream.offset
        first = stream.read_upto(1)
        if not first:
            return None
        if first == b"\xde":
            return None  # the 0xDE 0xDE end-of-file tag
        if first != b"*":
            raise damaged(path, start, f"expected a record header ('*'), found byte 0x{first[0]:02X}", index)
        header = CI_HEADER.unpack(first + stream.read(CI_HEADER.size - 1, "record header"))
        _, _, _, header_time, data_type, device_id, _, _ = header
        if data_type != 0:
            if not _skip_to_next_image(stream):
                return None
            continue
        frame = _read_image_record(stream, tz, index, path, start, header_time, device_id)
        return frame


def _read_image_record(
    stream: ByteStream, tz: tzinfo, index: int, path: Path, start: int, header_time: float, device_id: int
) -> SonarFrame:
    (rec_type, rec_version, image_version, start_range, end_range, range_comp, start_bearing, end_bearing) = (
        stream.unpack(IMAGE_HEAD, "image record header")
    )
    if rec_type != 1 or rec_version != 0xEFEF:
        raise damaged(path, start, f"bad image record signature {rec_type}/0x{rec_version:04X}", index)
    n_beams = end_bearing - start_bearing
    n_lines = end_range - start_range
    if n_beams < 2 or n_lines < 2 or n_beams > 65536 or n_lines > 1 << 20:
        raise damaged(path, start, f"implausible image size: {n_beams} beams x {n_lines} range lines", index)
    compression = None
    if image_version == 3:
        (compression,) = stream.unpack(struct.Struct("<H"), "compression type")
    (data_size,) = stream.unpack(struct.Struct("<I"), "image size")
    if data_size > 64 * n_beams * n_lines + 1024:
        raise damaged(path, start, f"image size {data_size} bytes is implausible", index)
    data_offset = stream.offset
    data = stream.read(data_size, "image data")
    bearings_rad = np.frombuffer(stream.read(8 * n_beams, "bearing table"), dtype="<f8")
    (
        state_flags,
        mod_freq_hz,
        aperture,
        tx_time,
        ping_flags,
        sos_m_s,
        gain_pct,
        chirp,
        sonar_type,
        platform,
        zoom_flag,
        end_tag,
    ) = stream.unpack(IMAGE_TAIL, "image record tail")
    if end_tag != 0xDEDE:
        if not zoom_flag:
            raise damaged(
                path, stream.offset - 2, f"image record ends with 0x{end_tag:04X}, not 0xDEDE", index
            )
        # An acoustic-zoom block follows; its layout is undocumented, so skip to the next image.
        stream.unread(struct.pack("<H", end_tag))
        _skip_to_next_image(stream)
    if compression == COMPRESSION_H264:
        raise InputError(
            f"record {index + 1} holds an H.264 image, which is not supported; export the log "
            "with zlib compression",
            file=path.name,
            field=f"offset {data_offset}",
        )
    zipped = compression == COMPRESSION_ZLIB if compression is not None else data_size != n_beams * n_lines
    if compression is not None and compression not in (COMPRESSION_ZLIB, COMPRESSION_NONE):
        raise damaged(path, data_offset, f"unknown image compression type {compression}", index)
    pixels = fast_zlib.decompress(data, bufsize=n_beams * n_lines) if zipped else data
    if len(pixels) % n_beams or len(pixels) // n_beams < 2:
        raise damaged(
            path,
            data_offset,
            f"image of {len(pixels)} bytes is not a whole number of {n_beams}-beam rows",
            index,
        )
    n_ranges = len(pixels) // n_beams
    if not (np.all(np.isfinite(bearings_rad)) and 1000 < sos_m_s < 2000 and mod_freq_hz > 0):
        raise damaged(
            path,
            start,
            f"implausible sound speed {sos_m_s} m/s, modulation frequency {mod_freq_hz} Hz or bearing table",
            index,
        )
    image: np.ndarray = np.frombuffer(pixels, dtype=np.uint8).reshape(n_ranges, n_beams)
    bearings = np.degrees(bearings_rad)
    if bearings[0] > bearings[-1]:
        # Gemini tables run from starboard (+) to port (-): flip into ascending order.
        bearings = bearings[::-1]
        image = image[:, ::-1]
    if not np.all(np.diff(bearings) > 0):
        raise damaged(path, start, "the bearing table is not strictly monotonic", index)
    metres_per_line = sos_m_s / (2.0 * mod_freq_hz)
    row_step_lines = n_lines / n_ranges
    range_min_m = start_range * metres_per_line
    range_max_m = (start_range + (n_ranges - 1) * row_step_lines) * metres_per_line
    time_1980 = tx_time if tx_time > 0 else header_time
    meta = {
        "format": "glf",
        "model": PLATFORMS.get(platform, f"Gemini platform {platform}"),
        "device_id": device_id,
        "ping_index": index,
        "sound_speed_m_s": float(sos_m_s),
        "modulation_frequency_hz": int(mod_freq_hz),
        "gain_percent": int(gain_pct),
        "ping_flags": int(ping_flags),
        "state_flags": int(state_flags),
        "chirp": bool(chirp),
        "sonar_type": int(sonar_type),
        "beamform_aperture": float(aperture),
        "range_compression": int(range_comp),
        "start_range_line": int(start_range),
        "end_range_line": int(end_range),
        "max_range_m": end_range * metres_per_line,
        "zoom": bool(zoom_flag),
    }
    return SonarFrame(
        np.ascontiguousarray(image),
        np.ascontiguousarray(bearings),
        float(range_min_m),
        float(range_max_m),
        glf_time_to_utc(time_1980, tz),
        meta,
    )


def _sniff(path: Path, head: bytes) -> bool:
    suffix = path.suffix.lower()
    if suffix in (".glf", ".dat"):
        return head[:4] == b"PK\x03\x04" or head[:1] == b"*"
    return False


register_reader(ReaderInfo("glf", (".glf", ".dat"), _sniff, read_glf))
