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
    body.write(
        struct.pack(
            "<HHHIIHII",
            1,
            0xEFEF,
            ping.image_version,
            ping.start_range,
            ping.end_range,
            ping.range_compression,
            0,
            n_beams,
        )
    )
    if ping.image_version == 3:
        body.write(struct.pack("<H", ping.compression))
    body.write(struct.pack("<I", len(data)))
    body.write(data)
    body.write(vendor_bearings_rad.astype("<f8").tobytes())
    body.write(
        struct.pack(
            "<IIfdHfhBBBB",
            0,
            ping.modulation_frequency_hz,
            1.0,
            ping.time_1980,
            ping.ping_flags,
            ping.sos_m_s,
            ping.gain_percent,
            0,
            2,
            ping.platform,
            1 if ping.zoom_block else 0,
        )
    )
    body.write(ping.zoom_block)
    body.write(struct.pack("<H", 0xDEDE))
    payload = body.getvalue()
    # The length field is unreliable in real files; write a wrong one so readers never trust it.
    return glf_ci_header(ping.time_1980, 0, ping.device_id, length=len(payload) // 3) + payload


def glf_status_record(time_1980: float, seed: int = 0) -> bytes:
    """A status record (dataType 3) with junk that includes '*' bytes, which readers must skip."""
    junk = np.random.default_rng(seed).integers(0, 256, 120, dtype=np.uint8).tobytes()
    return glf_ci_header(time_1980, 3, length=7) + b"**" + junk + struct.pack("<H", 0xDEDE)


def write_glf(
    path: Path,
    pings: list[GlfPing],
    *,
    as_zip: bool = True,
    status_every: int = 2,
    truncate_last: int = 0,
    end_tag: bool = True,
) -> bytes:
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
        base[r : r + 30, b : b + 15] += rng.exponential(120.0, size=(30, 15))
    return np.clip(base, 0, 255).astype(np.uint8)


# ---------------------------------------------------------------------------------------------
# Blueprint Oculus


@dataclass
class OculusPing:
    """One Oculus SimplePingResult in project conventions."""

    image: np.ndarray  # uint8 or uint16, rows = range, columns ascending bearing
    bearings_deg: np.ndarray  # multiples of 0.01 degree (the message's unit)
    time_s: float  # UTC epoch seconds
    range_resolution_m: float = 0.01
    ping_id: int = 1
    version: int = 1  # SimplePingResult V1 or V2
    gains: np.ndarray | None = None  # one u32 per range row
    frequency_hz: float = 1.2e6
    sos_m_s: float = 1500.0
    gain_percent: float = 50.0
    image_offset: int | None = None  # default: right after the bearings
    extra: dict[str, Any] = field(default_factory=dict)


def oculus_ping_message(ping: OculusPing) -> bytes:
    """An Oculus network message (header + SimplePingResult V1/V2 + bearings + image)."""
    n_ranges, n_beams = ping.image.shape
    wide = ping.image.dtype == np.uint16
    sample_bytes = 2 if wide else 1
    v2 = ping.version == 2
    bearings_at = 202 if v2 else 122
    image_offset = ping.image_offset or bearings_at + 2 * n_beams
    rows = ping.image.astype("<u2" if wide else "u1").view(np.uint8).reshape(n_ranges, n_beams * sample_bytes)
    if ping.gains is not None:
        gains = np.asarray(ping.gains, dtype="<u4").view(np.uint8).reshape(n_ranges, 4)
        rows = np.concatenate([gains, rows], axis=1)
    image_bytes = rows.tobytes()
    size = image_offset + len(image_bytes)
    msg = bytearray(size)
    flags = 0x19 | (0x02 if wide else 0) | (0x04 if ping.gains is not None else 0)
    struct.pack_into("<HHHHHIH", msg, 0, 0x4F53, 0x1ED4, 0, 0x23, 2 if v2 else 0, size - 16, 0)
    struct.pack_into(
        "<BBBBBdddd",
        msg,
        16,
        2,
        0,
        0,
        0,
        flags,
        n_ranges * ping.range_resolution_m,
        ping.gain_percent,
        ping.sos_m_s,
        0.0,
    )
    if v2:
        struct.pack_into("<II", msg, 89, ping.ping_id, 0)
        struct.pack_into("<ddddddd", msg, 97, ping.frequency_hz, 12.5, 1.0, 10.0, 1.0, -2.0, ping.sos_m_s)
        struct.pack_into(
            "<dBdHH", msg, 153, 123.0, 1 if wide else 0, ping.range_resolution_m, n_ranges, n_beams
        )
        struct.pack_into("<III", msg, 190, image_offset, len(image_bytes), size)
    else:
        struct.pack_into(
            "<IIddddI", msg, 53, ping.ping_id, 0, ping.frequency_hz, 12.5, 1.0, ping.sos_m_s, 123
        )
        struct.pack_into("<BdHH", msg, 97, 1 if wide else 0, ping.range_resolution_m, n_ranges, n_beams)
        struct.pack_into("<III", msg, 110, image_offset, len(image_bytes), size)
    centi = np.rint(np.asarray(ping.bearings_deg) * 100).astype("<i2")
    msg[bearings_at : bearings_at + 2 * n_beams] = centi.tobytes()
    msg[image_offset:] = image_bytes
    return bytes(msg)


def write_oculus_v1(
    path: Path,
    pings: list[OculusPing],
    *,
    compress: list[bool] | None = None,
    stamps: bool = False,
    truncate_last: int = 0,
) -> bytes:
    """A v1 (ViewPoint binary) .oculus log; each ping as an rt_oculusSonar item (type 10)."""
    out = io.BytesIO()
    out.write(
        struct.pack("<2I16s2H4xqd", 0x11223344, 48, b"Oculus", 1, 0, 0, pings[0].time_s if pings else 0.0)
    )

    def item(item_type: int, time_s: float, payload: bytes, compressed: bool) -> None:
        original = len(payload)
        if compressed:
            payload = struct.pack(">I", original) + zlib.compress(payload)
        out.write(
            struct.pack(
                "<2I2H4xdH2x2I4x",
                0xAABBCCDD,
                40,
                item_type,
                1,
                time_s,
                1 if compressed else 0,
                original,
                len(payload),
            )
        )
        out.write(payload)

    item(1, pings[0].time_s if pings else 0.0, b"<settings/>", False)
    for i, ping in enumerate(pings):
        item(10, ping.time_s, oculus_ping_message(ping), bool(compress and compress[i]))
        if stamps:
            seconds = int(ping.time_s)
            item(
                1010,
                ping.time_s - 5.0,
                struct.pack("<QQ", seconds, round((ping.time_s - seconds) * 1e9)),
                False,
            )
        item(30, ping.time_s, b"\x00" * 17, False)  # another sensor's item, to be skipped
    data = out.getvalue()
    if truncate_last:
        data = data[:-truncate_last]
    path.write_bytes(data)
    return data


def write_oculus_v2(path: Path, pings: list[OculusPing], *, compress: list[bool] | None = None) -> None:
    """A v2 (SQLite) .oculus log with the tables Oculus ViewPoint writes."""
    db = sqlite3.connect(path)
    db.executescript("""
        CREATE TABLE metadata(key TEXT, value TEXT);
        CREATE TABLE dataSources(dataSourceId INTEGER, dataSourceType INTEGER, dataSourceName TEXT);
        CREATE TABLE dataSourceProperties(dataSourceId INTEGER, key TEXT, value TEXT);
        CREATE TABLE data(entryId INTEGER PRIMARY KEY, timestamp INT, type INTEGER, dataSourceId INTEGER,
                          length INTEGER, payload BLOB);
        CREATE TABLE resources(id INTEGER); CREATE TABLE bookmarks(id INTEGER);
    """)
    db.execute("INSERT INTO dataSources VALUES (1, 10, 'Oculus M1200d')")
    db.execute(
        "INSERT INTO data(timestamp, type, dataSourceId, length, payload) VALUES (?, 1, 1, 3, ?)",
        (round(pings[0].time_s * 1000), b"cfg"),
    )
    for i, ping in enumerate(pings):
        message = oculus_ping_message(ping)
        payload = (
            struct.pack(">I", len(message)) + zlib.compress(message) if compress and compress[i] else message
        )
        db.execute(
            "INSERT INTO data(timestamp, type, dataSourceId, length, payload) VALUES (?, 10, 1, ?, ?)",
            (round(ping.time_s * 1000), len(message), payload),
        )
    db.commit()
    db.close()


# ---------------------------------------------------------------------------------------------
# ROS bags


def _ros_time(store: Any, t: float) -> Any:
    sec = int(t)
    return store.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=round((t - sec) * 1e9))


def _header(store: Any, t: float, frame_id: str, ros1: bool) -> Any:
    header_type = store.types["std_msgs/msg/Header"]
    if ros1:
        return header_type(seq=0, stamp=_ros_time(store, t), frame_id=frame_id)
    return header_type(stamp=_ros_time(store, t), frame_id=frame_id)


def projected_sonar_message(
    store: Any,
    image: np.ndarray,
    bearings_deg: np.ndarray,
    ranges_m: np.ndarray,
    t: float,
    *,
    ros1: bool = False,
    dtype: int = 0,
) -> Any:
    """marine_acoustic_msgs/ProjectedSonarImage with rows = range, APL beam directions."""
    vec = store.types["geometry_msgs/msg/Vector3"]
    az = np.radians(bearings_deg)
    directions = [vec(x=0.0, y=float(-np.sin(a)), z=float(np.cos(a))) for a in az]
    samples = image.astype({0: "u1", 2: "<u2", 8: "<f4"}[dtype])
    data = np.frombuffer(samples.tobytes(), dtype=np.uint8)
    info = store.types["marine_acoustic_msgs/msg/PingInfo"](
        frequency=np.float32(900e3),
        sound_speed=np.float32(1490.0),
        tx_beamwidths=np.zeros(0, np.float32),
        rx_beamwidths=np.zeros(0, np.float32),
    )
    img = store.types["marine_acoustic_msgs/msg/SonarImageData"](
        is_bigendian=False, dtype=dtype, beam_count=image.shape[1], data=data
    )
    return store.types["marine_acoustic_msgs/msg/ProjectedSonarImage"](
        header=_header(store, t, "sonar", ros1),
        ping_info=info,
        beam_directions=directions,
        ranges=np.asarray(ranges_m, dtype=np.float32),
        image=img,
    )


def legacy_sonar_message(
    store: Any,
    image: np.ndarray,
    bearings_deg: np.ndarray,
    ranges_m: np.ndarray,
    t: float,
    *,
    ros1: bool = True,
) -> Any:
    """acoustic_msgs/SonarImage (radians, 1-byte samples, rows = range)."""
    return store.types["acoustic_msgs/msg/SonarImage"](
        header=_header(store, t, "sonar", ros1),
        frequency=np.float32(720e3),
        sound_speed=np.float32(1500.0),
        azimuth_beamwidth=np.float32(0.01),
        elevation_beamwidth=np.float32(0.3),
        azimuth_angles=np.radians(bearings_deg).astype(np.float32),
        elevation_angles=np.zeros(0, np.float32),
        ranges=np.asarray(ranges_m, dtype=np.float32),
        is_bigendian=False,
        data_size=1,
        intensities=np.frombuffer(image.astype(np.uint8).tobytes(), dtype=np.uint8),
    )


def camera_message(
    store: Any, image_bgr: np.ndarray, t: float, *, ros1: bool = False, compressed: bool = False
) -> Any:
    if compressed:
        ok, png = cv2_imencode(".png", image_bgr)
        return store.types["sensor_msgs/msg/CompressedImage"](
            header=_header(store, t, "camera", ros1), format="png", data=png
        )
    height, width = image_bgr.shape[:2]
    return store.types["sensor_msgs/msg/Image"](
        header=_header(store, t, "camera", ros1),
        height=height,
        width=width,
        encoding="bgr8",
        is_bigendian=0,
        step=width * 3,
        data=np.frombuffer(image_bgr.tobytes(), dtype=np.uint8),
    )


def cv2_imencode(ext: str, image: np.ndarray) -> tuple[bool, np.ndarray]:
    import cv2

    ok, buf = cv2.imencode(ext, image)
    return ok, buf.reshape(-1)


def write_bag(path: Path, messages: list[tuple[str, str, float, Any]], *, ros1: bool) -> None:
    """Write (topic, msgtype, time_s, message) tuples as a ROS 1 .bag or a ROS 2 bag folder."""
    from app.core.formats.rosbag import sonar_typestore

    store = sonar_typestore(ros1)
    if ros1:
        from rosbags.rosbag1 import Writer as Writer1

        with Writer1(path) as writer:
            connections: dict[str, Any] = {}
            for topic, msgtype, t, msg in messages:
                if topic not in connections:
                    connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
                writer.write(connections[topic], round(t * 1e9), store.serialize_ros1(msg, msgtype))
    else:
        from rosbags.rosbag2 import Writer as Writer2

        with Writer2(path, version=8) as writer:
            connections = {}
            for topic, msgtype, t, msg in messages:
                if topic not in connections:
                    connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
                writer.write(connections[topic], round(t * 1e9), store.serialize_cdr(msg, msgtype))


# ---------------------------------------------------------------------------------------------
# Tritech Gemini .ecd


def pack_zero_runs(raw: bytes) -> bytes:
    """The ECD image code: runs of zeros as ``0x00 N`` (or ``0x01`` for one), other bytes literal."""
    out = bytearray()
    i, n = 0, len(raw)
    while i < n:
        if raw[i] == 0:
            j = i
            while j < n and raw[j] == 0 and j - i < 255:
                j += 1
            out += b"\x01" if j - i == 1 else bytes([0, j - i])
            i = j
        else:
            if raw[i] == 1:
                raise ValueError("the ECD code cannot store the pixel value 1")
            out.append(raw[i])
            i += 1
    return bytes(out)


def ecd_image_record(
    image: np.ndarray,
    bearings_deg: np.ndarray,
    time_1980: float,
    *,
    sos_m_s: float = 1500.0,
    modulation_frequency_hz: int = 56_250,
    gain: int = 40,
) -> bytes:
    """A target image record (3/0xCFCF) with a descending bearing table in radians."""
    n_ranges, n_beams = image.shape
    vendor = np.ascontiguousarray(image[:, ::-1])
    packed = pack_zero_runs(vendor.tobytes())
    ping = struct.pack(
        "<hBiBBfhhhhhhihfhhffihfhhhhBBBB",
        0,
        7,
        0,
        1,
        1,
        sos_m_s,
        0,
        gain,
        0,
        0,
        0,
        0,
        0,
        0,
        1.0,
        0,
        0,
        0.0,
        0.0,
        modulation_frequency_hz,
        n_beams,
        sos_m_s,
        1194,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
    )
    target = struct.pack("<HHdddd", 1, 2, time_1980, time_1980, 0.0, sos_m_s)
    header = struct.pack("<iBiiiiiii", 0x0C, 1, n_ranges, 0, n_beams, 0, n_ranges, 0, n_beams)
    table = np.radians(np.asarray(bearings_deg, dtype=np.float64)[::-1]).astype("<f8").tobytes()
    return (
        struct.pack("<HH", 3, 0xCFCF)
        + ping
        + target
        + header
        + table
        + struct.pack("<ii", n_beams, len(packed))
        + packed
        + struct.pack("<iH", len(packed), 0xDEDE)
    )


def write_ecd(
    path: Path, frames: list[tuple[np.ndarray, np.ndarray, float]], *, truncate_last: int = 0
) -> bytes:
    """A .ecd log: header, then per frame a sensor record, the image record and a ping tail."""
    out = io.BytesIO()
    out.write(struct.pack("<ii18s", 0x0F0F, 0, "Main Data".encode("utf-16-le")))
    for image, bearings, t in frames:
        out.write(struct.pack("<HH", 1, 0xEFEF) + b"\x05\x06sensor" + struct.pack("<H", 0xDEDE))
        out.write(ecd_image_record(image, bearings, t))
        out.write(struct.pack("<HH", 4, 0xBFBF) + b"tail\x00\x01" + struct.pack("<H", 0xDEDE))
    out.write(struct.pack("<H", 0xDEDE))
    data = out.getvalue()
    if truncate_last:
        data = data[:-truncate_last]
    path.write_bytes(data)
    return data


__all__ = [name for name in dir() if not name.startswith("_")]
