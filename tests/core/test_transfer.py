"""Optical-to-sonar box transfer (paper III.C) on synthetic frames and a simulated survey."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.core.bench import SyntheticObject, bench_camera, bench_geometry, synthetic_pair
from app.core.boxes import Box, iou
from app.core.bundle import load_bundle
from app.core.errors import InputError
from app.core.geometry import SonarGeometry, bearing_table_deg
from app.core.optics import CameraModel
from app.core.params import preset
from app.core.transfer import (
    bearing_band,
    expected_range_m,
    in_camera_view,
    label_bundle,
    optical_band,
    transfer,
    transfer_azimuths,
)

SMALL = SonarGeometry(0.0, 10.0, 200, bearing_table_deg(60, 64, "uniform"))


def _frame_with_object(rows: tuple[int, int], cols: tuple[int, int], value: int = 200) -> np.ndarray:
    image = np.full((200, 64), 5, np.uint8)
    image[rows[0] : rows[1], cols[0] : cols[1]] = value
    return image


def test_geometric_band_follows_the_bearing_table_and_yaw_offset() -> None:
    geometry = bench_geometry()
    c0, c1 = bearing_band(-10.0, 10.0, geometry)
    assert float(geometry.bearing_deg_at(c0)) == pytest.approx(-10.0, abs=1e-6)
    assert float(geometry.bearing_deg_at(c1)) == pytest.approx(10.0, abs=1e-6)
    yawed = dataclasses.replace(geometry, yaw_offset_deg=5.0)
    y0, _ = bearing_band(-10.0, 10.0, yawed)
    # The sonar looks 5 degrees to starboard of the camera: the same point is 5 degrees further port.
    assert float(yawed.bearing_deg_at(y0)) == pytest.approx(-15.0, abs=1e-6)


def test_linear_band_is_the_normalised_undistorted_x_times_the_sonar_width() -> None:
    camera = CameraModel(640, 480, 300.0, 300.0, 320.0, 240.0)
    box = Box(160.0, 100.0, 320.0, 200.0, "pot")
    c0, c1 = optical_band(box, camera, bench_geometry(), preset("paper"))
    assert (c0, c1) == pytest.approx((128.0, 256.0))


def test_size_prior_gives_the_range_of_a_known_object() -> None:
    camera = bench_camera()
    pair = synthetic_pair([SyntheticObject("pot", 4.0, 0.0, 0.4, 150.0)], bench_geometry(), camera, seed=1)
    assert expected_range_m(pair.optical_boxes[0], camera, {"pot": 0.4}) == pytest.approx(4.0, rel=0.1)
    assert expected_range_m(pair.optical_boxes[0], camera, {}) is None


def test_boxes_land_on_the_objects() -> None:
    geometry, camera = bench_geometry(), bench_camera()
    objects = [
        SyntheticObject("person", 5.0, -20.0, 1.2, 150.0),
        SyntheticObject("pot", 3.0, 15.0, 0.4, 170.0),
    ]
    pair = synthetic_pair(objects, geometry, camera, seed=4, seabed_m=None)
    result = transfer(pair.image, geometry, pair.optical_boxes, camera, preset("default"))
    assert len(result.bands) == 2
    assert all(0.0 <= d.confidence <= 1.0 for d in result.boxes)
    found = {d.box.label: d for d in result.boxes}
    for truth in pair.truth_boxes:
        assert truth.label in found, result.misses
        det = found[truth.label]
        assert iou(det.box.xyxy, truth.xyxy) > 0.3
        # Range and bearing extents agree with the pixel box.
        assert det.range_m[0] == pytest.approx(float(geometry.range_m_at(det.box.y0)), abs=1e-9)
        assert det.bearing_deg[0] < det.bearing_deg[1]


def test_default_is_closer_to_the_truth_than_paper_on_synthetic_frames() -> None:
    geometry, camera = bench_geometry(), bench_camera()
    rng = np.random.default_rng(0)
    scores: dict[str, list[float]] = {"paper": [], "default": []}
    for seed in range(4):
        objects = [
            SyntheticObject("person", float(rng.uniform(3, 7)), float(rng.uniform(-35, -5)), 1.2, 120.0),
            SyntheticObject("pan", float(rng.uniform(2.5, 6)), float(rng.uniform(5, 35)), 0.5, 90.0),
        ]
        pair = synthetic_pair(objects, geometry, camera, seed=seed)
        for name in scores:
            result = transfer(pair.image, geometry, pair.optical_boxes, camera, preset(name))
            by_label = {d.box.label: d.box for d in result.boxes}
            for truth in pair.truth_boxes:
                box = by_label.get(truth.label)
                scores[name].append(iou(box.xyxy, truth.xyxy) if box else 0.0)
    assert np.mean(scores["default"]) > np.mean(scores["paper"])


def test_objects_the_camera_does_not_show_are_told_apart() -> None:
    geometry, camera = bench_geometry(), bench_camera()
    pair = synthetic_pair(
        [SyntheticObject("person", 5.0, -20.0, 1.2, 150.0), SyntheticObject("pot", 3.0, 15.0, 0.4, 170.0)],
        geometry,
        camera,
        seed=1,
    )
    person, pot = sorted(pair.truth_boxes, key=lambda t: t.label)
    optical_person = [o for o in pair.optical_boxes if o.label == "person"]
    # Only the person is in the optical truth: the pot is outside the camera's view or too far.
    assert in_camera_view([person, pot], optical_person, camera, geometry) == [True, False]
    # A box of another class over the same columns does not count.
    as_pan = [dataclasses.replace(o, label="pan") for o in optical_person]
    assert in_camera_view([person], as_pan, camera, geometry) == [False]


def test_the_paper_chooses_the_nearest_cluster() -> None:
    image = np.full((200, 64), 5, np.uint8)
    image[40:50, 30:34] = 200  # something near the sonar in the same band
    image[120:140, 30:34] = 200  # the object further out
    paper = transfer_azimuths(image, SMALL, [("pot", -3.0, 3.0)], preset("paper"))
    assert 40 <= paper.boxes[0].box.y0 <= 42 and paper.boxes[0].box.y1 <= 52


def test_a_cluster_spilling_far_outside_the_band_is_rejected() -> None:
    image = np.full((200, 64), 5, np.uint8)
    image[100:110, 5:60] = 200  # a wide return crossing the whole band: not the object
    params = dataclasses.replace(preset("paper"), pixel_sigma=0.0)
    result = transfer_azimuths(image, SMALL, [("pot", -3.0, 3.0)], params)
    assert not result.boxes
    assert "outside the azimuth band" in result.misses[0].reason


def _speckle(shape: tuple[int, int], seed: int = 0, level: float = 12.0) -> np.ndarray:
    """Rayleigh speckle correlated over 3 rows x 3 beams, as a real sonar's is over its cell."""
    noise = np.random.default_rng(seed).rayleigh(1.0, shape).astype(np.float32)
    return np.asarray(cv2.blur(noise, (3, 3)) * level, dtype=np.float32)


def _clip(image: np.ndarray) -> np.ndarray:
    return np.clip(image, 0, 255).astype(np.uint8)


def test_default_finds_the_echo_confined_to_the_band_not_the_floor_spanning_it() -> None:
    """A bright tank floor (or seabed, or wall) crosses the band and its flanks: it cancels; the
    object, fainter but only over the band's bearings, is the one boxed."""
    image = _speckle((200, 64))
    image[40:70, :] += 90  # floor return across every beam, brighter than the object
    image[120:135, 28:36] += 60  # the object, over the band only
    result = transfer_azimuths(_clip(image), SMALL, [("Tire", -4.0, 4.0)], preset("default"))
    (found,) = result.boxes
    assert iou(found.box.xyxy, (28, 120, 36, 135)) > 0.6, found.box


def test_default_joins_an_echo_broken_by_a_short_gap_and_keeps_its_dim_tail() -> None:
    image = _speckle((200, 64), seed=2)
    image[100:108, 28:36] += 80  # bright leading edge
    image[109:125, 28:36] += 35  # the object's dimmer body after a one-row (5 cm) gap
    (found,) = transfer_azimuths(_clip(image), SMALL, [("Chain", -4.0, 4.0)], preset("default")).boxes
    assert 99 <= found.box.y0 <= 101 and 123 <= found.box.y1 <= 127


def test_of_two_like_echoes_the_one_casting_an_acoustic_shadow_wins() -> None:
    """An object above the floor hides the floor behind it; a patch of the floor itself does not."""
    image = _speckle((200, 64), seed=4)
    image[60:190, :] += 40  # the floor, lit across the sector
    image[80:88, 28:36] += 75  # a bright patch of floor, brighter than the object
    image[130:138, 28:36] += 60  # the object ...
    image[138:150, 28:36] -= 40  # ... and its shadow on the floor behind it
    (found,) = transfer_azimuths(_clip(image), SMALL, [("Valve", -4.0, 4.0)], preset("default")).boxes
    assert 128 <= found.box.y0 <= 131
    # (Without the shadow's weight, and without taking the shadow for a dark object itself.)
    no_shadow = dataclasses.replace(preset("default"), shadow_weight=0.0, dark_detect_sigma=0.0)
    (plain,) = transfer_azimuths(_clip(image), SMALL, [("Valve", -4.0, 4.0)], no_shadow).boxes
    assert plain.box.y0 < 100, plain.box  # without the shadow the patch, being as bright and nearer, wins


def test_an_object_darker_than_the_lit_floor_it_lies_on_is_boxed_from_its_lit_front() -> None:
    """Soft plastic on a bright floor returns less than the floor: a dark shape, with at most a thin
    lit front. The box covers the shape, not the floor's own bright near edge."""
    image = _speckle((200, 64), seed=5)
    image[60:190, :] += 70  # the floor, lit across the sector; its near edge is bright
    image[60:64, :] += 40
    image[110:113, 28:36] += 40  # the object's lit front ...
    image[113:150, 28:36] -= 60  # ... and its body, darker than the floor
    (found,) = transfer_azimuths(_clip(image), SMALL, [("Bottle", -4.0, 4.0)], preset("default")).boxes
    # From the lit front, not from where it darkens, to the far end of the shape.
    assert 109 <= found.box.y0 <= 111 and 148 <= found.box.y1 <= 152, found.box
    assert found.confidence > 0.5
    bright_only = dataclasses.replace(preset("default"), dark_detect_sigma=0.0)
    (plain,) = transfer_azimuths(_clip(image), SMALL, [("Bottle", -4.0, 4.0)], bright_only).boxes
    assert iou(plain.box.xyxy, (28, 110, 36, 150)) < 0.3, plain.box


def test_confidence_is_higher_for_a_clear_lone_echo_than_for_a_faint_one_with_a_rival() -> None:
    clear = _speckle((200, 64), seed=3)
    clear[120:135, 28:36] += 120
    faint = _speckle((200, 64), seed=3)
    faint[60:75, 28:36] += 30
    faint[120:135, 28:36] += 32  # a rival as strong, further out
    (a,) = transfer_azimuths(_clip(clear), SMALL, [("Can", -4.0, 4.0)], preset("default")).boxes
    (b,) = transfer_azimuths(_clip(faint), SMALL, [("Can", -4.0, 4.0)], preset("default")).boxes
    assert 0.0 <= b.confidence < a.confidence <= 1.0
    assert a.confidence > 0.5 and b.confidence < 0.3
    assert a.as_dict()["confidence"] == round(a.confidence, 4)


def test_a_survey_class_size_turns_the_range_prior_on_for_that_class_only() -> None:
    """Two echoes in the band; the size the survey gives for the class picks the one at its range."""
    geometry, camera = bench_geometry(), bench_camera()
    objects = [
        SyntheticObject("Valve", 3.0, 10.0, 0.4, 160.0),
        SyntheticObject("Valve", 6.0, 10.0, 0.4, 200.0),
    ]
    pair = synthetic_pair(objects, geometry, camera, seed=2, seabed_m=None)
    near_truth, far_truth = pair.truth_boxes
    box = pair.optical_boxes[0]  # the camera shows the near one (3 m)
    plain = transfer(pair.image, geometry, [box], camera, preset("default")).boxes[0].box
    sized = preset("default").with_class_sizes({"Valve": 0.4})
    with_prior = transfer(pair.image, geometry, [box], camera, sized).boxes[0].box
    assert iou(with_prior.xyxy, near_truth.xyxy) > 0.3
    assert iou(plain.xyxy, far_truth.xyxy) > 0.3  # without a size the stronger echo wins


def test_short_clusters_are_not_objects() -> None:
    image = _frame_with_object((100, 106), (30, 34))  # 6 rows: the paper needs more than 6
    result = transfer_azimuths(
        image,
        SMALL,
        [("pot", -3.0, 3.0)],
        dataclasses.replace(preset("paper"), closing_px=1, diffusion_iterations=0),
    )
    assert not result.boxes and "longer than 6 rows" in result.misses[0].reason
    image = _frame_with_object((100, 107), (30, 34))
    result = transfer_azimuths(
        image,
        SMALL,
        [("pot", -3.0, 3.0)],
        dataclasses.replace(preset("paper"), closing_px=1, diffusion_iterations=0),
    )
    assert result.boxes and result.boxes[0].box.xyxy == (30.0, 100.0, 34.0, 107.0)


@pytest.mark.parametrize("name", ["paper", "default"])
@pytest.mark.parametrize("value", [0, 77, 255])
def test_empty_or_constant_frames_give_no_box_and_a_reason(name: str, value: int) -> None:
    image = np.full((200, 64), value, np.uint8)
    result = transfer_azimuths(image, SMALL, [("pot", -5.0, 5.0)], preset(name))
    assert not result.boxes
    assert result.misses[0].reason


def test_band_outside_the_sonar_sector_is_a_miss() -> None:
    image = _frame_with_object((100, 120), (30, 34))
    result = transfer_azimuths(image, SMALL, [("pot", 40.0, 50.0)], preset("paper"))
    assert result.misses[0].reason == "outside the sonar field of view"


@pytest.mark.parametrize("preset_name", ["paper", "default"])
def test_odd_frames_and_boxes_never_crash_and_boxes_stay_in_the_frame(preset_name: str) -> None:
    """Noise, stripes, saturation, blocks; boxes cut by the frame, huge or tiny, unknown classes."""
    camera, rng = bench_camera(), np.random.default_rng(1)
    grids = [SMALL, SonarGeometry(0.5, 12.0, 300, bearing_table_deg(130, 96, "uniform"))]
    for trial in range(24):
        geometry = grids[trial % 2]
        rows, cols = geometry.shape
        image = [
            rng.integers(0, 256, (rows, cols), dtype=np.uint8),
            np.full((rows, cols), 255, np.uint8),
            np.where(np.arange(rows)[:, None] % 3 == 0, 255, 0).repeat(cols, axis=1).astype(np.uint8),
            np.where(rng.random((rows, cols)) < 0.5, 255, 0).astype(np.uint8),
        ][trial % 4]
        image[rng.integers(0, rows) :, rng.integers(0, cols) :] //= 2
        boxes = []
        for _ in range(4):
            x0, y0 = float(rng.uniform(-40, camera.width - 2)), float(rng.uniform(-40, camera.height - 2))
            x1 = min(x0 + float(rng.uniform(1, camera.width)), camera.width + 30.0)
            y1 = min(y0 + float(rng.uniform(1, camera.height)), camera.height + 30.0)
            if x1 > 0 and y1 > 0:
                boxes.append(Box(x0, y0, x1, y1, str(rng.choice(["person", "pot", "pan", "tyre"]))))
        result = transfer(image, geometry, boxes, camera, preset(preset_name))
        assert len(result.boxes) + len(result.misses) == len(boxes)
        for d in result.boxes:
            assert 0 <= d.box.x0 < d.box.x1 <= cols and 0 <= d.box.y0 < d.box.y1 <= rows


@pytest.mark.parametrize(
    ("box", "needle"),
    [
        (Box(math.nan, 0, 10, 10, "pot"), "finite"),
        (Box(50, 0, 10, 10, "pot"), "reversed"),
        (Box(2000, 10, 2100, 20, "pot"), "outside"),
    ],
)
def test_bad_optical_boxes_are_refused(box: Box, needle: str) -> None:
    with pytest.raises(InputError, match=needle):
        transfer(np.zeros((1500, 512), np.uint8), bench_geometry(), [box], bench_camera(), preset("default"))


def test_bad_azimuths_are_refused() -> None:
    with pytest.raises(InputError, match="DEG0 < DEG1"):
        transfer_azimuths(np.zeros((200, 64), np.uint8), SMALL, [("pot", 5.0, -5.0)], preset("default"))


def test_label_bundle_over_processes_matches_one_process(sim_bundle: Path) -> None:
    bundle = load_bundle(sim_bundle)
    params = preset("default")
    one = list(label_bundle(bundle, params, workers=1))
    two = list(label_bundle(bundle, params, workers=2))
    assert [r.sonar_index for r in one] == list(range(len(bundle.sonar_frames)))
    assert [[d.box for d in r.boxes] for r in one] == [[d.box for d in r.boxes] for r in two]
    assert any(r.boxes for r in one)


def test_default_gives_a_band_of_speckle_alone_a_miss_or_a_doubtful_box_and_the_object_a_sure_one() -> None:
    """Off the object there is no echo: empty water is a miss with its reason, or a box the review
    queue puts first (low confidence), never one as sure as the object's."""
    bands = [("Can", -4.0, 4.0), ("Can", 18.0, 26.0)]  # the object's bearings, then empty water
    loose = dataclasses.replace(preset("default"), detect_sigma=0.0)
    missed, loose_boxed = 0, 0
    for seed in range(100, 120):
        image = _speckle((200, 64), seed=seed)
        image[120:135, 28:36] += 60  # the object, over bearings -4..4 deg
        result = transfer_azimuths(_clip(image), SMALL, bands, preset("default"))
        on_object = [d for d in result.boxes if d.optical_index == 0]
        assert len(on_object) == 1 and iou(on_object[0].box.xyxy, (28, 120, 36, 135)) > 0.6, seed
        assert on_object[0].confidence > 0.9, seed
        off_object = [d for d in result.boxes if d.optical_index == 1]
        if off_object:
            assert off_object[0].confidence < 0.35, (seed, off_object[0].confidence)
        else:
            missed += 1
            (miss,) = result.misses
            assert "strong enough to be an object" in miss.reason
            assert f"detect_sigma is {preset('default').detect_sigma:g}" in miss.reason
        loose_boxed += any(
            d.optical_index == 1 for d in transfer_azimuths(_clip(image), SMALL, bands, loose).boxes
        )
    assert missed >= 4, missed
    assert loose_boxed == 20  # without the test every empty band gets a box on a noise blip
