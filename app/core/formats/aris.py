"""Sound Metrics ARIS ``.aris`` (DDF_05): a 1024-byte file header, then per frame a 1024-byte
frame header and ``beams x samples`` uint8 samples (rows = samples, columns = beams).

Bearings are not in the file: they come from the beam tables in :mod:`aris_beams` chosen by beam
count and lens. Beam 0 is the right-most (starboard) beam and the SDK gives it a negative angle,
so each bearing is negated and the columns reversed into ascending (port-negative) order.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from app.core.errors import InputError
from app.core.formats.aris_beams import BEAM_CENTRES_DEG
from app.core.formats.base import ByteStream, ReaderInfo, SonarFrame, Truncated, damaged, register_reader

FILE_SIGNATURE = 0x05464444  # b"DDF\x05"
HEADER_BYTES = 1024
SYSTEM_TYPES = {0: "ARIS 1800", 1: "ARIS 3000", 2: "ARIS 1200"}


def beams_for_ping_mode(ping_mode: int) -> int | None:
    """Beam count from FrameHeader.PingMode (1-2: 48, 3-5: 96, 6-8: 64, 9-12: 128)."""
    if 1 <= ping_mode <= 2:
        return 48
    if 3 <= ping_mode <= 5:
        return 96
    if 6 <= ping_mode <= 8:
        return 64
    if 9 <= ping_mode <= 12:
        return 128
    return None


def beam_table_name(n_beams: int, large_lens: bool) -> str | None:
    """Which beam table fits a beam count and lens (None when none is known)."""
    if n_beams == 48:
        return "ARIS_Telephoto_48" if large_lens else "ARIS1800_1200_48"
    if n_beams == 96:
        return "ARIS_Telephoto_96" if large_lens else "ARIS1800_96"
    if n_beams in (64, 128) and not large_lens:
        return f"ARIS3000_{n_beams}"
    return None


def bearings_deg_for(n_beams: int, large_lens: bool) -> np.ndarray | None:
    """Ascending bearings (port negative) of the columns after the beam order is reversed."""
    name = beam_table_name(n_beams, large_lens)
    if name is None:
        return None
    centres = np.asarray(BEAM_CENTRES_DEG[name], dtype=np.float64)
    return -centres[::-1]


def _u32(buf: bytes, off: int) -> int:
    return int(struct.unpack_from("<I", buf, off)[0])


def _f32(buf: bytes, off: int) -> float:
    return float(struct.unpack_from("<f", buf, off)[0])


def _f64(buf: bytes, off: int) -> float:
    return float(struct.unpack_from("<d", buf, off)[0])


def read_aris(path: Path, **_: Any) -> Iterator[SonarFrame]:
    """Stream the frames of an ARIS recording."""
    path = Path(path)
    n_frames = 0
    with path.open("rb") as fh:
        stream = ByteStream(fh)
        try:
            file_header = stream.read(HEADER_BYTES, "file header")
        except Truncated as exc:
            raise damaged(path, exc.offset, f"the ARIS file header is cut short: {exc}", 0) from None
        if _u32(file_header, 0) != FILE_SIGNATURE:
            raise InputError("not an ARIS file (no DDF_05 signature)", file=path.name, field="offset 0")
        serial = _u32(file_header, 44)
        while not stream.at_end():
            start = stream.offset
            try:
                header = stream.read(HEADER_BYTES, f"frame {n_frames + 1} header")
                ping_mode = _u32(header, 436)
                n_beams = beams_for_ping_mode(ping_mode)
                n_samples = _u32(header, 468)
                if n_beams is None:
                    raise damaged(
                        path, start + 436, f"frame {n_frames + 1} has unknown PingMode {ping_mode}", n_frames
                    )
                if not 2 <= n_samples <= 1 << 16:
                    raise damaged(
                        path,
                        start + 468,
                        f"frame {n_frames + 1} has implausible SamplesPerBeam {n_samples}",
                        n_frames,
                    )
                samples = stream.read(n_beams * n_samples, f"frame {n_frames + 1} samples")
            except Truncated as exc:
                raise damaged(
                    path, exc.offset, f"frame {n_frames + 1} is cut short: {exc}", n_frames
                ) from None
            frame = _frame(path, header, samples, n_beams, n_samples, serial, start, n_frames)
            n_frames += 1
            yield frame


def _frame(
    path: Path,
    header: bytes,
    samples: bytes,
    n_beams: int,
    n_samples: int,
    serial: int,
    start: int,
    index: int,
) -> SonarFrame:
    sound_speed = _f32(header, 464)
    sample_period_us = _u32(header, 452)
    start_delay_us = _u32(header, 476)
    large_lens = bool(_u32(header, 480))
    if not 1000 < sound_speed < 2000 or sample_period_us == 0:
        raise damaged(
            path,
            start + 464,
            f"frame {index + 1} has implausible SoundSpeed {sound_speed} or SamplePeriod {sample_period_us}",
            index,
        )
    if _u32(header, 516) == 0:
        raise InputError(
            f"frame {index + 1} holds samples in the sonar's raw order (ReorderedSamples = 0); "
            "re-export it with ARIScope",
            file=path.name,
            field=f"offset {start + 516}",
        )
    bearings = bearings_deg_for(n_beams, large_lens)
    if bearings is None:
        raise InputError(
            f"no beam table is known for {n_beams} beams with the telephoto lens",
            file=path.name,
            field=f"offset {start + 480}",
        )
    window_start_m = start_delay_us * 1e-6 * sound_speed / 2.0
    sample_m = sample_period_us * 1e-6 * sound_speed / 2.0
    data = np.frombuffer(samples, dtype=np.uint8).reshape(n_samples, n_beams)
    image = np.ascontiguousarray(data[:, ::-1])  # beam 0 is right-most: reverse to port-first
    system = _u32(header, 484)
    meta = {
        "format": "aris",
        "model": SYSTEM_TYPES.get(system, f"ARIS system {system}"),
        "serial_number": serial,
        "frame_index": _u32(header, 0),
        "ping_mode": _u32(header, 436),
        "frequency": "high" if _u32(header, 440) else "low",
        "large_lens": large_lens,
        "beam_table": beam_table_name(n_beams, large_lens),
        "sound_speed_m_s": sound_speed,
        "sample_period_us": sample_period_us,
        "sample_start_delay_us": start_delay_us,
        "window_start_m": window_start_m,
        "window_end_m": window_start_m + sample_m * n_samples,
        "frame_rate_hz": _f32(header, 460),
        "salinity": _u32(header, 520),
        "depth_m": _f32(header, 128),
        "heading_deg": _f32(header, 152),
        "pitch_deg": _f32(header, 136),
        "roll_deg": _f32(header, 144),
        "latitude_deg": _f64(header, 172),
        "longitude_deg": _f64(header, 180),
        "intensity_db_per_count": 80.0 / 255.0,
    }
    timestamp_s = struct.unpack_from("<Q", header, 4)[0] * 1e-6
    return SonarFrame(
        image, bearings, window_start_m, window_start_m + sample_m * (n_samples - 1), float(timestamp_s), meta
    )


def _sniff(path: Path, head: bytes) -> bool:
    return len(head) >= 4 and struct.unpack_from("<I", head, 0)[0] == FILE_SIGNATURE


register_reader(ReaderInfo("aris", (".aris",), _sniff, read_aris))
