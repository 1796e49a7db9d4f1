"""ROS 1 and ROS 2 bags written with rosbags: sonar and camera topics come back exactly."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from app.core.errors import InputError
from app.core.formats import open_sonar_log
from app.core.formats.rosbag import (
    LEGACY_SONAR_IMAGE,
    PROJECTED_SONAR_IMAGE,
    bag_topics,
    iter_bag_images,
    sonar_typestore,
)

from .writers import camera_message, legacy_sonar_message, projected_sonar_message, write_bag

BEARINGS = np.degrees(np.arcsin(np.linspace(-0.7, 0.7, 32)))
RANGES = np.linspace(0.5, 10.0, 60)


def _images(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (RANGES.size, BEARINGS.size), dtype=np.uint8) for _ in range(n)]


@pytest.mark.parametrize("ros1", [True, False])
def test_projected_sonar_and_camera_topics(tmp_path: Path, ros1: bool) -> None:
    store = sonar_typestore(ros1)
    images = _images(3)
    camera = [np.full((24, 32, 3), 40 * i, np.uint8) for i in range(3)]
    messages = []
    for i, image in enumerate(images):
        t = 1.7e9 + i * 0.1
        messages.append(
            (
                "/oculus/sonar_image",
                PROJECTED_SONAR_IMAGE,
                t,
                projected_sonar_message(store, image, BEARINGS, RANGES, t, ros1=ros1),
            )
        )
        messages.append(
            (
                "/camera/image_raw",
                "sensor_msgs/msg/Image",
                t + 0.01,
                camera_message(store, camera[i], t + 0.01, ros1=ros1),
            )
        )
        messages.append(
            (
                "/camera/compressed",
                "sensor_msgs/msg/CompressedImage",
                t + 0.02,
                camera_message(store, camera[i], t + 0.02, ros1=ros1, compressed=True),
            )
        )
    bag = tmp_path / ("run.bag" if ros1 else "run_ros2")
    write_bag(bag, messages, ros1=ros1)
    frames = list(open_sonar_log(bag))
    assert len(frames) == 3
    for i, frame in enumerate(frames):
        np.testing.assert_array_equal(frame.image, images[i])
        np.testing.assert_allclose(frame.bearings_deg, BEARINGS, atol=1e-4)
        assert frame.range_min_m == pytest.approx(0.5) and frame.range_max_m == pytest.approx(10.0)
        assert frame.timestamp_s == pytest.approx(1.7e9 + i * 0.1, abs=1e-6)
        assert frame.meta["sound_speed_m_s"] == pytest.approx(1490.0)
    assert bag_topics(bag)["/camera/image_raw"] == "sensor_msgs/msg/Image"
    raw = list(iter_bag_images(bag, topic="/camera/image_raw"))
    packed = list(iter_bag_images(bag, topic="/camera/compressed"))
    for i in range(3):
        np.testing.assert_array_equal(raw[i][1], camera[i])
        np.testing.assert_array_equal(packed[i][1], camera[i])
        assert raw[i][0] == pytest.approx(1.7e9 + i * 0.1 + 0.01, abs=1e-6)
    with pytest.raises(InputError, match="several camera topics"):
        list(iter_bag_images(bag))


def test_legacy_sonar_image_and_16_bit_projected(tmp_path: Path) -> None:
    store = sonar_typestore(True)
    image = _images(1)[0]
    wide = (image.astype(np.uint16) << 8) | 0x7F
    bag = tmp_path / "legacy.bag"
    write_bag(
        bag,
        [
            (
                "/sonar/legacy",
                LEGACY_SONAR_IMAGE,
                5.0,
                legacy_sonar_message(store, image, BEARINGS[::-1], RANGES, 5.0),
            ),
            (
                "/sonar/wide",
                PROJECTED_SONAR_IMAGE,
                5.1,
                projected_sonar_message(store, wide, BEARINGS, RANGES, 5.1, ros1=True, dtype=2),
            ),
        ],
        ros1=True,
    )
    with pytest.raises(InputError, match="several sonar topics"):
        list(open_sonar_log(bag))
    (legacy,) = open_sonar_log(bag, topic="/sonar/legacy")
    # Stored starboard-first: the reader puts the columns back in ascending order.
    np.testing.assert_array_equal(legacy.image, image[:, ::-1])
    np.testing.assert_allclose(legacy.bearings_deg, BEARINGS, atol=1e-4)
    (wide_frame,) = open_sonar_log(bag, topic="/sonar/wide")
    np.testing.assert_array_equal(wide_frame.image, image)


def test_non_uniform_ranges_are_resampled_to_an_even_axis(tmp_path: Path) -> None:
    store = sonar_typestore(False)
    ranges = np.geomspace(0.5, 10.0, 60)
    image = np.tile(np.linspace(0, 250, 60).astype(np.uint8)[:, None], (1, BEARINGS.size))
    bag = tmp_path / "uneven"
    write_bag(
        bag,
        [("/s", PROJECTED_SONAR_IMAGE, 1.0, projected_sonar_message(store, image, BEARINGS, ranges, 1.0))],
        ros1=False,
    )
    (frame,) = open_sonar_log(bag)
    assert frame.meta["ranges_resampled"] is True
    assert frame.range_min_m == pytest.approx(0.5) and frame.range_max_m == pytest.approx(10.0)
    even = np.linspace(0.5, 10.0, 60)
    expected = np.interp(even, ranges, image[:, 0].astype(float))
    np.testing.assert_allclose(frame.image[:, 0], expected, atol=1.0)


def test_missing_topic_and_damaged_bag(tmp_path: Path) -> None:
    store = sonar_typestore(True)
    bag = tmp_path / "x.bag"
    messages = [
        (
            "/s",
            PROJECTED_SONAR_IMAGE,
            1.0 + i,
            projected_sonar_message(store, img, BEARINGS, RANGES, 1.0 + i, ros1=True),
        )
        for i, img in enumerate(_images(4))
    ]
    write_bag(bag, messages, ros1=True)
    with pytest.raises(InputError, match="no sonar topic '/nope'"):
        list(open_sonar_log(bag, topic="/nope"))
    data = bag.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="cut.bag"):
        list(open_sonar_log(cut))
