"""ROS 1 and ROS 2 bags through ``rosbags``: sonar and camera topics.

Sonar: ``marine_acoustic_msgs/ProjectedSonarImage`` and the older ``acoustic_msgs/SonarImage``
(types registered from their message definitions below, since ``rosbags`` does not ship them).
Camera: ``sensor_msgs/Image`` and ``sensor_msgs/CompressedImage``. Topics are chosen by name;
with none given, the bag's only sonar (or camera) topic is used.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from functools import lru_cache
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from app.core.errors import InputError
from app.core.formats.base import (
    ReaderInfo,
    SonarFrame,
    ascending_columns,
    register_reader,
    resample_rows,
    to_uint8,
)

PROJECTED_SONAR_IMAGE = "marine_acoustic_msgs/msg/ProjectedSonarImage"
LEGACY_SONAR_IMAGE = "acoustic_msgs/msg/SonarImage"
SONAR_TYPES = (PROJECTED_SONAR_IMAGE, LEGACY_SONAR_IMAGE)
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")

# Message definitions (apl-ocean-engineering/marine_msgs and the older hydrographic_msgs).
MESSAGE_DEFINITIONS = {
    "marine_acoustic_msgs/msg/PingInfo": """
float32 frequency
float32 sound_speed
float32[] tx_beamwidths
float32[] rx_beamwidths
""",
    "marine_acoustic_msgs/msg/SonarImageData": """
uint32 DTYPE_UINT8=0
uint32 DTYPE_INT8=1
uint32 DTYPE_UINT16=2
uint32 DTYPE_INT16=3
uint32 DTYPE_UINT32=4
uint32 DTYPE_INT32=5
uint32 DTYPE_UINT64=6
uint32 DTYPE_INT64=7
uint32 DTYPE_FLOAT32=8
uint32 DTYPE_FLOAT64=9
bool is_bigendian
uint32 dtype
uint32 beam_count
uint8[] data
""",
    PROJECTED_SONAR_IMAGE: """
std_msgs/Header header
marine_acoustic_msgs/PingInfo ping_info
geometry_msgs/Vector3[] beam_directions
float32[] ranges
marine_acoustic_msgs/SonarImageData image
""",
    LEGACY_SONAR_IMAGE: """
std_msgs/Header header
float32 frequency
float32 sound_speed
float32 azimuth_beamwidth
float32 elevation_beamwidth
float32[] azimuth_angles
float32[] elevation_angles
float32[] ranges
bool is_bigendian
uint8 data_size
uint8[] intensities
""",
}
DTYPES = {0: "u1", 1: "i1", 2: "u2", 3: "i2", 4: "u4", 5: "i4", 6: "u8", 7: "i8", 8: "f4", 9: "f8"}


@lru_cache(maxsize=2)
def sonar_typestore(ros1: bool = False) -> Any:
    """A ``rosbags`` type store that knows the sonar message types."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for name, text in MESSAGE_DEFINITIONS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def bag_topics(path: Path) -> dict[str, str]:
    """Topic -> message type of every connection in a bag."""
    reader = _open(path)
    try:
        return {c.topic: c.msgtype for c in reader.connections}
    finally:
        reader.close()


def _open(path: Path) -> Any:
    from rosbags.highlevel import AnyReader

    try:
        reader = AnyReader([_bag_path(path)], default_typestore=sonar_typestore())
        reader.open()
    except Exception as exc:  # rosbags raises several unrelated error types for unreadable bags
        raise InputError(f"cannot open the bag: {exc}", file=path.name) from None
    return reader


def _bag_path(path: Path) -> Path:
    if (
        path.is_file()
        and path.suffix.lower() in (".db3", ".mcap")
        and (path.parent / "metadata.yaml").exists()
    ):
        return path.parent
    return path


def _choose(reader: Any, path: Path, topic: str | None, kinds: tuple[str, ...], what: str) -> Any:
    connections = [c for c in reader.connections if c.msgtype in kinds]
    if topic is not None:
        chosen = [c for c in connections if c.topic == topic]
        if not chosen:
            found = ", ".join(f"{c.topic} ({c.msgtype})" for c in reader.connections) or "none"
            raise InputError(
                f"the bag has no {what} topic {topic!r}; its topics: {found}", file=path.name, field="topic"
            )
        return chosen
    topics = sorted({c.topic for c in connections})
    if not topics:
        raise InputError(
            f"the bag has no {what} topic (looked for {', '.join(kinds)})", file=path.name, field="topic"
        )
    if len(topics) > 1:
        raise InputError(
            f"the bag has several {what} topics ({', '.join(topics)}); choose one",
            file=path.name,
            field="topic",
        )
    return [c for c in connections if c.topic == topics[0]]


def _stamp_s(msg: Any, log_time_ns: int) -> float:
    stamp = getattr(getattr(msg, "header", None), "stamp", None)
    if stamp is not None and (stamp.sec or stamp.nanosec):
        return stamp.sec + stamp.nanosec * 1e-9
    return log_time_ns * 1e-9


def _messages(
    path: Path, topic: str | None, kinds: tuple[str, ...], what: str
) -> Iterator[tuple[Any, Any, int]]:
    reader = _open(path)
    count = 0
    try:
        connections = _choose(reader, path, topic, kinds, what)
        iterator = reader.messages(connections=connections)
        while True:
            try:
                connection, log_time_ns, raw = next(iterator)
                msg = reader.deserialize(raw, connection.msgtype)
            except StopIteration:
                return
            except InputError:
                raise
            except Exception as exc:  # a damaged chunk or message surfaces as various rosbags errors
                raise InputError(
                    f"{what} message {count + 1} is damaged ({exc}); the {count} message(s) before "
                    "it were read",
                    file=path.name,
                    field=f"message {count + 1}",
                ) from None
            count += 1
            yield connection, msg, log_time_ns
    finally:
        reader.close()


def read_rosbag(path: Path, *, topic: str | None = None, **_: Any) -> Iterator[SonarFrame]:
    """Stream sonar frames from a ROS 1 ``.bag`` or a ROS 2 bag folder."""
    path = Path(path)
    for index, (connection, msg, log_time_ns) in enumerate(_messages(path, topic, SONAR_TYPES, "sonar")):
        decode = _projected if connection.msgtype == PROJECTED_SONAR_IMAGE else _legacy
        try:
            frame = decode(msg)
        except (ValueError, IndexError) as exc:
            raise InputError(
                f"sonar message {index + 1} on {connection.topic} is malformed: {exc}",
                file=path.name,
                field=f"message {index + 1}",
            ) from None
        frame.timestamp_s = _stamp_s(msg, log_time_ns)
        frame.meta.update(topic=connection.topic, message_index=index)
        yield frame


def _samples(data: Any, dtype: str, big_endian: bool, n_ranges: int, n_beams: int) -> np.ndarray:
    kind = np.dtype(dtype).newbyteorder(">" if big_endian else "<")
    values = np.frombuffer(np.asarray(data, dtype=np.uint8).tobytes(), dtype=kind)
    if values.size != n_ranges * n_beams:
        raise ValueError(f"{values.size} samples for {n_ranges} ranges x {n_beams} beams")
    return to_uint8(values.reshape(n_ranges, n_beams).astype(kind.newbyteorder("=")))


def _uniform_rows(image: np.ndarray, ranges: np.ndarray) -> tuple[np.ndarray, float, float, bool]:
    """Rows on an evenly spaced range axis (resampled linearly when the message's is not)."""
    if ranges.size < 2 or not np.all(np.diff(ranges) > 0):
        raise ValueError("ranges must ascend")
    uniform = np.linspace(ranges[0], ranges[-1], ranges.size)
    step = (ranges[-1] - ranges[0]) / (ranges.size - 1)
    if np.max(np.abs(ranges - uniform)) <= 1e-3 * step:
        return image, float(ranges[0]), float(ranges[-1]), False
    return resample_rows(image, ranges, uniform), float(ranges[0]), float(ranges[-1]), True


def _projected(msg: Any) -> SonarFrame:
    directions = msg.beam_directions
    bearings = np.degrees(np.array([math.atan2(-d.y, d.z) for d in directions], dtype=np.float64))
    ranges = np.asarray(msg.ranges, dtype=np.float64)
    n_beams = int(msg.image.beam_count) or len(directions)
    if n_beams != len(directions):
        raise ValueError(f"beam_count {n_beams} but {len(directions)} beam directions")
    dtype = DTYPES.get(int(msg.image.dtype))
    if dtype is None:
        raise ValueError(f"unknown image dtype {msg.image.dtype}")
    image = _samples(msg.image.data, dtype, bool(msg.image.is_bigendian), ranges.size, n_beams)
    image, bearings = ascending_columns(image, bearings)
    image, r0, r1, resampled = _uniform_rows(image, ranges)
    meta = {
        "format": "rosbag",
        "message_type": PROJECTED_SONAR_IMAGE,
        "frequency_hz": float(msg.ping_info.frequency),
        "sound_speed_m_s": float(msg.ping_info.sound_speed),
        "frame_id": msg.header.frame_id,
        "ranges_resampled": resampled,
    }
    return SonarFrame(image, bearings, r0, r1, 0.0, meta)


def _legacy(msg: Any) -> SonarFrame:
    bearings = np.degrees(np.asarray(msg.azimuth_angles, dtype=np.float64))
    ranges = np.asarray(msg.ranges, dtype=np.float64)
    size = int(msg.data_size)
    kinds = {1: "u1", 2: "u2", 4: "u4"}
    if size not in kinds:
        raise ValueError(f"unsupported data_size {size}")
    image = _samples(msg.intensities, kinds[size], bool(msg.is_bigendian), ranges.size, bearings.size)
    image, bearings = ascending_columns(image, bearings)
    image, r0, r1, resampled = _uniform_rows(image, ranges)
    meta = {
        "format": "rosbag",
        "message_type": LEGACY_SONAR_IMAGE,
        "frequency_hz": float(msg.frequency),
        "sound_speed_m_s": float(msg.sound_speed),
        "frame_id": msg.header.frame_id,
        "ranges_resampled": resampled,
    }
    return SonarFrame(image, bearings, r0, r1, 0.0, meta)


def iter_bag_images(path: Path, *, topic: str | None = None) -> Iterator[tuple[float, np.ndarray]]:
    """(UTC seconds, BGR or grey uint8 image) of each camera message on a topic."""
    path = Path(path)
    for index, (connection, msg, log_time_ns) in enumerate(_messages(path, topic, IMAGE_TYPES, "camera")):
        try:
            image = _decode_image(msg, connection.msgtype)
        except ValueError as exc:
            raise InputError(
                f"camera message {index + 1} on {connection.topic}: {exc}",
                file=path.name,
                field=f"message {index + 1}",
            ) from None
        yield _stamp_s(msg, log_time_ns), image


def _decode_image(msg: Any, msgtype: str) -> np.ndarray:
    data = np.asarray(msg.data, dtype=np.uint8)
    if msgtype.endswith("CompressedImage"):
        image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
        if image is None:
            raise ValueError(f"cannot decode the {msg.format!r} image")
        return image
    height, width, step, encoding = int(msg.height), int(msg.width), int(msg.step), str(msg.encoding).lower()
    channels = {
        "mono8": 1,
        "8uc1": 1,
        "bgr8": 3,
        "rgb8": 3,
        "8uc3": 3,
        "bgra8": 4,
        "rgba8": 4,
        "mono16": 1,
        "16uc1": 1,
    }
    if encoding not in channels:
        raise ValueError(f"unsupported image encoding {encoding!r}")
    depth = 2 if "16" in encoding else 1
    if data.size < height * step or step < width * channels[encoding] * depth:
        raise ValueError(f"{data.size} bytes is too few for {width}x{height} {encoding}")
    rows = data[: height * step].reshape(height, step)[:, : width * channels[encoding] * depth]
    if depth == 2:
        wide = np.ascontiguousarray(rows).view(">u2" if msg.is_bigendian else "<u2").reshape(height, width)
        return to_uint8(wide.astype(np.uint16))
    image = np.ascontiguousarray(rows).reshape(height, width, channels[encoding])
    if encoding == "rgb8":
        return cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    if encoding == "rgba8":
        return cv2.cvtColor(image, cv2.COLOR_RGBA2BGR)
    if encoding == "bgra8":
        return cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    return image[:, :, 0] if channels[encoding] == 1 else image


def is_bag(path: Path) -> bool:
    if path.is_dir():
        return (path / "metadata.yaml").exists()
    return path.suffix.lower() in (".bag", ".mcap", ".db3")


def _sniff(path: Path, head: bytes) -> bool:
    if path.is_dir():
        return (path / "metadata.yaml").exists()
    return head.startswith(b"#ROSBAG V2.0") or head.startswith(b"\x89MCAP")


register_reader(ReaderInfo("rosbag", (".bag", ".mcap", ".db3"), _sniff, read_rosbag))
