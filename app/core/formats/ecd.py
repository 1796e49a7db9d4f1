"""Tritech Gemini ``.ecd`` logs (the older Gemini software): a record stream with zero-run images.

Layout (see docs/formats.md): a file header (``i32, i32``, 9 UTF-16LE characters), then records
``u16 type, u16 version`` (1/0xEFEF sensor, 2/0xDFDF target, 3/0xCFCF target image, 4/0xBFBF ping
tail, 5/0xAFAF acoustic zoom) ending in ``0xDEDE``; ``0xDEDE`` as a type ends the file. Only the
target image records are decoded; the others are skipped to their end tag.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Iterator
from datetime import tzinfo
from pathlib import Path
from typing import Any

import numpy as np

from app.core.formats.base import (
    ByteStream,
    ReaderInfo,
    SonarFrame,
    Truncated,
    damaged,
    register_reader,
    to_uint8,
)
from app.core.formats.glf import glf_time_to_utc, resolve_timezone

FILE_HEADER = struct.Struct("<ii18s")
RECORD_HEAD = struct.Struct("<HH")
CPING = struct.Struct("<hBiBBfhhhhhhihfhhffihfhhhhBBBB")
CTGTREC = struct.Struct("<HHdddd")
CTGTIMG = struct.Struct("<iBiiiiiii")
RECORD_VERSIONS = {1: 0xEFEF, 2: 0xDFDF, 3: 0xCFCF, 4: 0xBFBF, 5: 0xAFAF}
TARGET_IMAGE = 3
END_TAG = 0xDEDE
ZERO_RUN = re.compile(rb"\x00(.)|\x01", re.DOTALL)


def unpack_zero_runs(data: bytes, size: int) -> bytes:
    """Undo the ECD image code: ``0x00 N`` is N zeros, ``0x01`` one zero, other bytes literal."""
    out = ZERO_RUN.sub(lambda m: b"\x00" * (m.group(1)[0] if m.group(1) is not None else 1), data)
    # The reference reader stops at the image size and leaves missing pixels zero.
    return out[:size] if len(out) >= size else out + b"\x00" * (size - len(out))


def _skip_to_end_tag(stream: ByteStream) -> None:
    previous = b""
    while True:
        chunk = stream.read_upto(1 << 16)
        if not chunk:
            raise Truncated(stream.offset, "record end tag", 2, 0)
        window = previous + chunk
        at = window.find(b"\xde\xde")
        if at >= 0:
            stream.unread(window[at + 2 :])
            return
        previous = window[-1:]


def read_ecd(path: Path, *, timezone: str | None = None, **_: Any) -> Iterator[SonarFrame]:
    """Stream the target image records of a Gemini ``.ecd`` log as frames."""
    path = Path(path)
    tz = resolve_timezone(timezone)
    n_frames = 0
    with path.open("rb") as fh:
        stream = ByteStream(fh)
        try:
            stream.unpack(FILE_HEADER, "file header")
        except Truncated as exc:
            raise damaged(path, exc.offset, f"the file header is cut short: {exc}", 0) from None
        while True:
            start = stream.offset
            try:
                head = stream.read_upto(2)
                if len(head) < 2 or struct.unpack("<H", head)[0] == END_TAG:
                    return
                (version,) = struct.unpack("<H", stream.read(2, "record version"))
                record_type = struct.unpack("<H", head)[0]
                if RECORD_VERSIONS.get(record_type) != version:
                    raise damaged(path, start, f"unknown record {record_type}/0x{version:04X}", n_frames)
                if record_type != TARGET_IMAGE:
                    _skip_to_end_tag(stream)
                    continue
                frame = _target_image(stream, tz, path, start, n_frames)
            except Truncated as exc:
                raise damaged(
                    path, exc.offset, f"record {n_frames + 1} is cut short: {exc}", n_frames
                ) from None
            n_frames += 1
            yield frame


def _target_image(stream: ByteStream, tz: tzinfo, path: Path, start: int, index: int) -> SonarFrame:
    ping = stream.unpack(CPING, "ping header")
    sos_at_xd, main_gain, mod_freq, n_beams, ping_flags = ping[5], ping[7], ping[19], ping[20], ping[25]
    tid, pid2, tx_time, _end_time, tx_angle, sos_avg = stream.unpack(CTGTREC, "target record")
    _mask, bpp, n_ranges, b0, b1, r0, r1, _dual, n_bearings = stream.unpack(CTGTIMG, "target image header")
    if not (0 < n_beams <= 4096 and 0 < n_bearings <= n_beams and 1 < n_ranges <= 1 << 16 and bpp in (1, 2)):
        raise damaged(
            path,
            start,
            f"implausible image: {n_bearings} of {n_beams} beams x {n_ranges} ranges, {bpp} bytes per pixel",
            index,
        )
    if not (1000 < sos_avg < 2000 and 1000 < sos_at_xd < 2000 and mod_freq > 0):
        raise damaged(
            path, start, f"implausible sound speed {sos_avg} m/s or modulation frequency {mod_freq}", index
        )
    table = np.frombuffer(stream.read(8 * n_beams, "bearing table"), dtype="<f8")
    stream.read(4, "bearing count")
    (packed_size,) = struct.unpack("<i", stream.read(4, "image size"))
    if not 0 <= packed_size <= 2 * n_bearings * n_ranges * bpp + 1024:
        raise damaged(path, stream.offset - 4, f"image size {packed_size} bytes is implausible", index)
    packed = stream.read(packed_size, "image data")
    stream.read(4, "sample count")
    (tag,) = struct.unpack("<H", stream.read(2, "end tag"))
    if tag != END_TAG:
        raise damaged(path, stream.offset - 2, f"image record ends with 0x{tag:04X}, not 0xDEDE", index)
    pixels = unpack_zero_runs(packed, n_bearings * n_ranges * bpp)
    samples = np.frombuffer(pixels, dtype="<u2" if bpp == 2 else np.uint8).reshape(n_ranges, n_bearings)
    image: np.ndarray = to_uint8(samples.astype(np.uint16)) if bpp == 2 else samples
    if n_bearings == n_beams:
        bearings_rad = table
    elif 0 <= b0 < b1 <= n_beams and b1 - b0 == n_bearings:
        bearings_rad = table[b0:b1]
    else:
        raise damaged(
            path, start, f"{n_bearings} image beams do not fit the {n_beams}-beam table ({b0}..{b1})", index
        )
    bearings = np.degrees(bearings_rad)
    if bearings[0] > bearings[-1]:
        # Tables run from starboard (+60 degrees) to port: flip into ascending order.
        bearings = bearings[::-1]
        image = image[:, ::-1]
    if not (np.all(np.isfinite(bearings)) and np.all(np.diff(bearings) > 0)):
        raise damaged(path, start, "the bearing table is not strictly monotonic", index)
    metres_per_line = sos_at_xd / (2.0 * mod_freq)
    meta = {
        "format": "ecd",
        "model": "Tritech Gemini",
        "ping_index": index,
        "sound_speed_m_s": float(sos_at_xd),
        "sound_speed_avg_m_s": float(sos_avg),
        "modulation_frequency_hz": int(mod_freq),
        "gain": int(main_gain),
        "ping_flags": int(ping_flags),
        "target_id": int(tid),
        "ping_id": int(pid2),
        "tx_angle": float(tx_angle),
        "range_lines": [int(r0), int(r1)],
        "max_range_m": n_ranges * metres_per_line,
    }
    return SonarFrame(
        np.ascontiguousarray(image),
        np.ascontiguousarray(bearings),
        0.0,
        (n_ranges - 1) * metres_per_line,
        glf_time_to_utc(tx_time, tz),
        meta,
    )


def _sniff(path: Path, head: bytes) -> bool:
    return path.suffix.lower() == ".ecd" and len(head) >= FILE_HEADER.size


register_reader(ReaderInfo("ecd", (".ecd",), _sniff, read_ecd))
