"""Writers that build native log files from their documented layouts, for the reader tests.

Each writer takes frames in the project's conventions (ascending bearings, row 0 nearest) and
stores them the way the vendor does (descending Gemini tables, right-most ARIS beam first, ...),
so a reader passes only if it undoes every vendor quirk.
"""

from __future__ import annotations

import io
import sqlite3
import struct
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

# ---------------------------------------------------------------------------------------------
# Tritech Gemini .glf


@dataclass
class GlfPing:
    """One Gemini ping in project conventions, with the fields the record stores."""

    image: np.ndarray  # uint8, rows = range lines from start_range, columns ascending bearing
    bearings_deg: np.ndarray  # ascending
    time_1980: float  # seconds since 1980-01-01, recording PC local time
    start_range: int = 0
    sos_m_s: float = 1500.0
    modulation_frequency_hz: int = 56_250
    gain_percent: int = 60
    platform: int = 1
    device_id: int = 1194
    ping_flags: int = 0
    image_version: int = 3
    compression: int = 0  # 0 zlib, 1 none (image_version 3 only)
    range_compression: int = 0
    zoom_block: bytes = b""  # bytes of an acoustic-zoom block between the tail and 0xDEDE

    @property
    def end_range(self) -> int:
        return self.start_range + self.image.shape[0]


def glf_ci_header(time_1980: float, data_type: int, device_id: int = 1194, length: int = 0) -> bytes:
    return struct.pack("<cBIdBHHH", b"*", 2, length, time_1980, data_type, device_id, 0, 0)


def glf_image_record(ping: GlfPing) -> bytes:
    """CI header + image record bytes, with the bearing table stored descending in radians."""
    n_ranges, n_beams = ping.image.shape
    vendor_image = np.ascontiguousarray(ping.image[:, ::-1])
    vendor_bearings_rad = np.radians(np.asarray(ping.bearings_deg, dtype=np.float64)[::-1])
    raw = vendor_image.tobytes()
    compressed = ping.compression == 0 if ping.image_version == 3 else True
    data = zlib.compress(raw, 1) if compressed else raw
    body = io.BytesIO()
    body.write(struct.pack("<HHHIIHII", 1, 0xEFEF, ping.image_version, ping.start_range, ping.end_range,
                           ping.range_compression, 0, n_beams))
    if ping.image_version == 3:
        body.write(struct.pack("<H", ping.compression))
    body.write(struct.pack("<I", len(data)))
    body.write(data)
    body.write(vendor_bearings_rad.astype("<f8").tobytes())
    body.write(struct.pack("<IIfdHfhBBBB", 0, ping.modulation_frequency_hz, 1.0, ping.time_1980, ping.ping_flags,
                           ping.sos_m_s, ping.gain_percent, 0, 2, ping.platform, 1 if ping.zoom_block else 0))
    body.write(ping.zoom_block)
    body.write(struct.pack("<H", 0xDEDE))
    payload = body.getvalue()
    # The length field is unreliable in real files; write a wrong one so readers never trust it.
    return glf_ci_header(ping.time_1980, 0, ping.device_id, length=len(payload) // 3) + payload


def glf_status_record(time_1980: float, seed: int = 0) -> bytes:
    """A status record (dataType 3) with junk that includes '*' bytes, which readers must skip."""
    junk = np.random.default_rng(seed).integers(0, 256, 120, dtype=np.uint8).tobytes()
    return glf_ci_header(time_1980, 3, length=7) + b"**" + junk + struct.pack("<H", 0xDEDE)


def write_glf(path: Path, pings: list[GlfPing], *, as_zip: bool = True, status_every: int = 2,
              truncate_last: int = 0, end_tag: bool = True) -> bytes:
    """Write a .glf (zip with .dat and .cfg) or a bare .dat; returns the .dat bytes."""
    dat = io.BytesIO()
    for i, ping in enumerate(pings):
        if status_every and i % status_every == 0:
            dat.write(glf_status_record(ping.time_1980, i))
        dat.write(glf_image_record(ping))
    if end_tag and not truncate_last:
        dat.write(b"\xde\xde")
    data = dat.getvalue()
    if truncate_last:
        data = data[:-truncate_last]
    if as_zip:
        with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            zf.writestr(path.stem + ".cfg", "<logHeader><0>x</0></logHeader>")
            zf.writestr(path.stem + ".dat", data)
    else:
        path.write_bytes(data)
    return data


def sine_bearings_deg(n_beams: int, fov_deg: float = 120.0) -> np.ndarray:
    """Gemini-like non-uniform table: equally spaced in sin(bearing), denser at the centre."""
    half = np.sin(np.radians(fov_deg / 2))
    return np.degrees(np.arcsin(np.linspace(-half, half, n_beams)))


def sonar_like_image(n_ranges: int, n_beams: int, seed: int = 0) -> np.ndarray:
    """Speckled, mostly dark polar image with a few bright returns (compresses like real data)."""
    rng = np.random.default_rng(seed)
    base = rng.exponential(12.0, size=(n_ranges, n_beams))
    for _ in range(3):
        r, b = rng.integers(0, n_ranges - 40), rng.integers(0, n_beams - 20)
        base[r:r + 30, b:b + 15] += rng.exponential(120.0, size=(30, 15))
    return np.clip(base, 0, 255).astype(np.uint8)


__all__ = [name for name in dir() if not name.startswith("_")]
_unused: list[Any] = [sqlite3, field]
