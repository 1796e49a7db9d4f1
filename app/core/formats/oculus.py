"""Blueprint Subsea Oculus logs: v1 ``.oculus`` (binary log items) and v2 ``.oculus`` (SQLite).

Both hold the sonar's own network messages; frames come from SimplePingResult messages
(V1 and V2 layouts), 8/16/24/32-bit samples, with optional per-row gain words (kept in
``meta["row_gains"]``, not applied). Range of row i is its bin centre, ``(i + 0.5) * resolution``.
"""

from __future__ import annotations

import contextlib
import sqlite3
import struct
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from app.core.errors import InputError
from app.core.formats.base import (
    ByteStream,
    ReaderInfo,
    SonarFrame,
    Truncated,
    ascending_columns,
    damaged,
    register_reader,
    to_uint8,
)

MESSAGE_HEADER = struct.Struct("<HHHHHIH")  # oculusId, src, dst, msgId, msgVersion, payloadSize, spare
OCULUS_ID = 0x4F53
MSG_SIMPLE_PING_RESULT = 0x23
LOG_HEADER = struct.Struct("<2I16s2H4xqd")
LOG_ITEM = struct.Struct("<2I2H4xdH2x2I4x")
LOG_FILE_MAGIC = 0x11223344
LOG_ITEM_MAGIC = 0xAABBCCDD
ITEM_SONAR = 10
ITEM_SONAR_STAMP = 1010
SQLITE_MAGIC = b"SQLite format 3\x00"
SAMPLE_BYTES = {0: 1, 1: 2, 2: 3, 3: 4}


class PingLayout:
    """Field offsets of one SimplePingResult version."""

    def __init__(self, version: int) -> None:
        self.version = version
        if version == 2:
            self.ping_id, self.frequency, self.temperature, self.pressure = 89, 97, 105, 113
            self.sos_used, self.data_size, self.range_res, self.n_ranges, self.n_beams = (
                145,
                161,
                162,
                170,
                172,
            )
            self.image_offset, self.image_size, self.message_size, self.bearings = 190, 194, 198, 202
            self.heading = 121
        else:
            self.ping_id, self.frequency, self.temperature, self.pressure = 53, 61, 69, 77
            self.sos_used, self.data_size, self.range_res, self.n_ranges, self.n_beams = 85, 97, 98, 106, 108
            self.image_offset, self.image_size, self.message_size, self.bearings = 110, 114, 118, 122
            self.heading = -1  # V1 carries no attitude


LAYOUTS = {1: PingLayout(1), 2: PingLayout(2)}


def is_simple_ping(message: bytes) -> bool:
    if len(message) < MESSAGE_HEADER.size:
        return False
    oculus_id, _, _, msg_id, _, _, _ = MESSAGE_HEADER.unpack_from(message)
    return oculus_id == OCULUS_ID and msg_id == MSG_SIMPLE_PING_RESULT


def parse_simple_ping(
    message: bytes, timestamp_s: float, *, file: str = "", offset: int = 0, index: int = 0
) -> SonarFrame:
    """Decode one SimplePingResult network message (V1 or V2) into a frame."""

    def bad(reason: str) -> InputError:
        return damaged(file or "message", offset, f"ping message {index + 1}: {reason}", index)

    if len(message) < MESSAGE_HEADER.size:
        raise bad("shorter than its header")
    oculus_id, src, _, msg_id, msg_version, payload_size, _ = MESSAGE_HEADER.unpack_from(message)
    if oculus_id != OCULUS_ID or msg_id != MSG_SIMPLE_PING_RESULT:
        raise bad(f"not a SimplePingResult (id 0x{oculus_id:04X}, message 0x{msg_id:02X})")
    lay = LAYOUTS[2 if msg_version == 2 else 1]
    if len(message) < lay.bearings:
        raise bad(f"{len(message)} bytes is shorter than the SimplePingResult V{lay.version} header")
    data_size = message[lay.data_size]
    n_ranges, n_beams = struct.unpack_from("<HH", message, lay.n_ranges)
    image_offset, image_size, _ = struct.unpack_from("<III", message, lay.image_offset)
    range_res_m = struct.unpack_from("<d", message, lay.range_res)[0]
    sample_bytes = SAMPLE_BYTES.get(data_size)
    if sample_bytes is None:
        raise bad(f"unknown sample size code {data_size}")
    if n_ranges < 2 or n_beams < 2 or not (0 < range_res_m < 10):
        raise bad(f"implausible image {n_beams} beams x {n_ranges} ranges at {range_res_m} m")
    if len(message) < lay.bearings + 2 * n_beams:
        raise bad("the bearing table runs past the end of the message")
    bearings = (
        np.frombuffer(message, dtype="<i2", count=n_beams, offset=lay.bearings).astype(np.float64) / 100.0
    )
    row_plain = n_beams * sample_bytes
    # The GainSend flag is unreliable: gain words are present exactly when the rows are 4 bytes longer.
    if image_size == n_ranges * (row_plain + 4):
        row_bytes, has_gain = row_plain + 4, True
    elif image_size == n_ranges * row_plain:
        row_bytes, has_gain = row_plain, False
    else:
        raise bad(
            f"image size {image_size} fits neither {n_ranges} rows of {row_plain} bytes nor rows with gain "
            "words"
        )
    if image_offset + image_size > len(message):
        raise bad(
            f"the image ({image_size} bytes at {image_offset}) runs past the end of the message "
            f"({len(message)} bytes)"
        )
    rows: np.ndarray = np.frombuffer(message, dtype=np.uint8, count=image_size, offset=image_offset).reshape(
        n_ranges, row_bytes
    )
    gains = None
    if has_gain:
        gains = rows[:, :4].copy().view("<u4").reshape(-1)
        rows = rows[:, 4:]
    if sample_bytes == 1:
        image = rows
    elif sample_bytes == 3:
        wide = np.zeros((n_ranges, n_beams, 4), dtype=np.uint8)
        wide[:, :, :3] = rows.reshape(n_ranges, n_beams, 3)
        image = to_uint8(wide.view("<u4").reshape(n_ranges, n_beams) << 8)
    else:
        samples = np.ascontiguousarray(rows).view(f"<u{sample_bytes}").reshape(n_ranges, n_beams)
        image = to_uint8(samples)
    image, bearings = ascending_columns(image, bearings, file=file, offset=offset)
    flags = message[20]
    meta: dict[str, Any] = {
        "format": "oculus",
        "model": "Blueprint Oculus",
        "device_id": int(src),
        "message_version": int(msg_version),
        "ping_id": int(struct.unpack_from("<I", message, lay.ping_id)[0]),
        "master_mode": int(message[16]),
        "frequency_hz": float(struct.unpack_from("<d", message, lay.frequency)[0]),
        "sound_speed_m_s": float(struct.unpack_from("<d", message, lay.sos_used)[0]),
        "gain_percent": float(struct.unpack_from("<d", message, 29)[0]),
        "range_setting": float(struct.unpack_from("<d", message, 21)[0]),
        "fire_flags": int(flags),
        "temperature_c": float(struct.unpack_from("<d", message, lay.temperature)[0]),
        "pressure": float(struct.unpack_from("<d", message, lay.pressure)[0]),
        "range_resolution_m": float(range_res_m),
        "sample_bits": 8 * sample_bytes,
    }
    if lay.heading >= 0:
        heading, pitch, roll = struct.unpack_from("<ddd", message, lay.heading)
        meta.update(heading_deg=float(heading), pitch_deg=float(pitch), roll_deg=float(roll))
    if gains is not None:
        meta["row_gains"] = gains.tolist()
    del payload_size
    return SonarFrame(
        image, bearings, 0.5 * range_res_m, (n_ranges - 0.5) * range_res_m, float(timestamp_s), meta
    )


def q_uncompress(data: bytes) -> bytes:
    """Qt's qUncompress: a 4-byte big-endian length, then a zlib stream."""
    if len(data) < 4:
        raise zlib.error("compressed payload shorter than its length prefix")
    expected = struct.unpack(">I", data[:4])[0]
    out = zlib.decompress(data[4:])
    if len(out) != expected:
        raise zlib.error(f"payload inflates to {len(out)} bytes, its prefix says {expected}")
    return out


def iter_raw_messages(fh: BinaryIO, *, file: str = "") -> Iterator[tuple[int, bytes]]:
    """Consecutive raw Oculus network messages (as captured from the socket): (offset, bytes)."""
    stream = ByteStream(fh)
    while not stream.at_end():
        start = stream.offset
        try:
            head = stream.read(MESSAGE_HEADER.size, "message header")
            oculus_id, _, _, _, _, payload_size, _ = MESSAGE_HEADER.unpack(head)
            if oculus_id != OCULUS_ID:
                raise damaged(file, start, f"no Oculus message header (0x{oculus_id:04X})", 0)
            body = stream.read(payload_size, "message body")
        except Truncated as exc:
            raise damaged(file, exc.offset, f"message cut short: {exc}", 0) from None
        yield start, head + body


def read_oculus(path: Path, **_: Any) -> Iterator[SonarFrame]:
    """Stream SimplePingResult frames from a v1 (binary) or v2 (SQLite) ``.oculus`` log."""
    path = Path(path)
    with path.open("rb") as fh:
        head = fh.read(len(SQLITE_MAGIC))
    if head == SQLITE_MAGIC:
        yield from _read_v2(path)
    else:
        yield from _read_v1(path)


def _read_v1(path: Path) -> Iterator[SonarFrame]:
    n_frames = 0
    with path.open("rb") as fh:
        stream = ByteStream(fh)
        try:
            magic, header_size, _source, _version, encryption, _key, _created = stream.unpack(
                LOG_HEADER, "log header"
            )
        except Truncated as exc:
            raise damaged(path, exc.offset, f"the log header is cut short: {exc}", 0) from None
        if magic != LOG_FILE_MAGIC:
            raise InputError("not an Oculus log (no 0x11223344 header)", file=path.name, field="offset 0")
        if encryption:
            raise InputError(
                "the Oculus log is encrypted; export it unencrypted from Oculus ViewPoint",
                file=path.name,
                field="offset 26",
            )
        stream.skip(max(0, header_size - LOG_HEADER.size), "log header")
        pending: SonarFrame | None = None
        while True:
            start = stream.offset
            try:
                if stream.at_end():
                    break
                (item_magic, item_size, item_type, _ver, item_time, compression, _orig, payload_size) = (
                    stream.unpack(LOG_ITEM, "log item header")
                )
                if item_magic != LOG_ITEM_MAGIC:
                    raise damaged(
                        path, start, f"expected a log item (0xAABBCCDD), found 0x{item_magic:08X}", n_frames
                    )
                stream.skip(max(0, item_size - LOG_ITEM.size), "log item header")
                payload_offset = stream.offset
                payload = stream.read(payload_size, f"log item payload ({payload_size} bytes)")
            except Truncated as exc:
                if pending is not None:
                    yield pending
                    n_frames += 1
                raise damaged(path, exc.offset, f"log item cut short: {exc}", n_frames) from None
            if item_type == ITEM_SONAR_STAMP and pending is not None and len(payload) >= 16:
                seconds, nanos = struct.unpack_from("<QQ", payload)
                pending.timestamp_s = seconds + nanos * 1e-9
                continue
            if item_type != ITEM_SONAR:
                continue
            try:
                message = q_uncompress(payload) if compression == 1 else payload
            except zlib.error as exc:
                if pending is not None:
                    yield pending
                    n_frames += 1
                raise damaged(
                    path, payload_offset, f"compressed ping payload is corrupt: {exc}", n_frames
                ) from None
            if not is_simple_ping(message):
                continue
            try:
                frame = parse_simple_ping(
                    message,
                    item_time,
                    file=str(path),
                    offset=payload_offset,
                    index=n_frames + (pending is not None),
                )
            except InputError:
                if pending is not None:
                    yield pending  # the frames before a damaged ping still come out
                raise
            if pending is not None:
                yield pending
                n_frames += 1
            pending = frame
        if pending is not None:
            yield pending


def _read_v2(path: Path) -> Iterator[SonarFrame]:
    n_frames = 0
    entry = None
    try:
        with contextlib.closing(sqlite3.connect(f"file:{path}?mode=ro", uri=True)) as db:
            cursor = db.execute("SELECT entryId, timestamp, payload FROM data ORDER BY entryId")
            for entry, timestamp_ms, payload in cursor:
                if not isinstance(payload, bytes):
                    continue
                message = payload
                if not is_simple_ping(message):
                    try:
                        message = q_uncompress(payload)
                    except zlib.error:
                        continue
                    if not is_simple_ping(message):
                        continue
                yield parse_simple_ping(
                    message, float(timestamp_ms) / 1000.0, file=f"{path.name} entry {entry}", index=n_frames
                )
                n_frames += 1
    except sqlite3.DatabaseError as exc:
        where = f"after entry {entry}" if entry is not None else "at the start"
        raise InputError(
            f"the Oculus v2 (SQLite) log is damaged {where}: {exc}; the {n_frames} frame(s) before "
            "it were read",
            file=path.name,
            field="data",
        ) from None


def _sniff(path: Path, head: bytes) -> bool:
    if len(head) >= 4 and struct.unpack_from("<I", head)[0] == LOG_FILE_MAGIC:
        return True
    return path.suffix.lower() == ".oculus" and head.startswith(SQLITE_MAGIC)


register_reader(ReaderInfo("oculus", (".oculus",), _sniff, read_oculus))
