"""Optical-to-sonar box transfer (paper III.C) on synthetic frames and a simulated survey."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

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
    found = {d.box.label: d for d in result.boxes}
    for truth in pair.truth_boxes:
        assert truth.label in found, result.misses
        det = found[truth.label]
        assert iou(det.box.xyxy, truth.xyxy) > 0.3
        # Range and bearing extents agree with the pixel box.
        assert det.range_m[0] == pytest.approx(float(geometry.range_m_at(det.box.y0)), abs=1e-9)
        assert det.bearing_deg[0] < det.bearing_deg[1]


def test_default_box_is_drawn_around_an_echo_of_its_closed_stage() -> None:
    """What the review page shows for `default` explains its box: the closed stage's echo."""
    geometry, camera = bench_geometry(), bench_camera()
    pair = synthetic_pair(
        [SyntheticObject("pot", 3.0, 15.0, 0.4, 170.0)], geometry, camera, seed=4, seabed_m=None
    )
    params = preset("default")
    result = transfer(pair.image, geometry, pair.optical_boxes, camera, params)
    stages = result.stages
    assert stages.contrast is not None
    # binarised = contrast above the edge threshold; closed = the pieces of it holding a seed.
    assert np.array_equal(stages.binarised > 0, stages.contrast > params.blob_edge_sigma)
    assert not np.any((stages.closed > 0) & (stages.binarised == 0))
    x0, y0, x1, y1 = (int(v) for v in result.boxes[0].box.xyxy)
    echo = stages.closed[y0:y1, x0:x1] > 0
    # The box is tight around closed-stage echo: every edge row and column of it holds some.
    assert echo[0].any() and echo[-1].any() and echo[:, 0].any() and echo[:, -1].any()
    assert iou(result.boxes[0].box.xyxy, pair.truth_boxes[0].xyxy) > 0.5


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


def test_default_fits_the_box_columns_to_the_echo_when_the_optical_band_is_off() -> None:
    geometry, camera = bench_geometry(), bench_camera()
    pair = synthetic_pair(
        [SyntheticObject("pot", 3.0, 15.0, 0.4, 170.0)], geometry, camera, seed=4, seabed_m=None
    )
    truth = pair.truth_boxes[0]
    # A detector box whose edges sit 25 % of its width to the right (jitter, parallax, time gap).
    b = pair.optical_boxes[0]
    shifted = Box(b.x0 + 0.25 * b.width, b.y0, b.x1 + 0.25 * b.width, b.y1, b.label, b.score)
    unfitted = dataclasses.replace(preset("default"), blob_margin_deg=0.0)
    fitted = transfer(pair.image, geometry, [shifted], camera, preset("default")).boxes[0].box
    plain = transfer(pair.image, geometry, [shifted], camera, unfitted).boxes[0].box
    assert iou(fitted.xyxy, truth.xyxy) > iou(plain.xyxy, truth.xyxy) + 0.05
    assert abs(fitted.x0 - truth.x0) < abs(plain.x0 - truth.x0)


def _first_object_boxes(
    objects: list[SyntheticObject], seed: int, **overrides: object
) -> tuple[list[Box], list[Box]]:
    """Truth boxes of a clean synthetic frame, and `default`'s boxes (with overrides) for the
    optical box of its first object only: the others are there to be seen by the sonar alone."""
    geometry, camera = bench_geometry(), bench_camera()
    pair = synthetic_pair(objects, geometry, camera, seed=seed, seabed_m=None)
    params = dataclasses.replace(preset("default"), **overrides)
    result = transfer(pair.image, geometry, pair.optical_boxes[:1], camera, params)
    return pair.truth_boxes, [d.box for d in result.boxes]


POT_AND_WEIGHT = [
    SyntheticObject("pot", 4.0, 10.0, 0.4, 170.0),
    SyntheticObject("pot", 4.32, 10.5, 0.25, 170.0),
]


def test_a_pot_box_leaves_out_the_mooring_weight_just_behind_it() -> None:
    """A rigid object's echo is one blob: the weight 8 cm behind the pot is another echo."""
    (pot, weight), (box,) = _first_object_boxes(POT_AND_WEIGHT, seed=3)
    assert box.y1 <= weight.y0 and iou(box.xyxy, pot.xyxy) > 0.6
    _, (joined,) = _first_object_boxes(POT_AND_WEIGHT, seed=3, merge_gap_by_class_m={"pot": 0.12})
    assert joined.y1 > weight.y0  # joined over 12 cm, the box takes the weight in


@pytest.mark.parametrize("seed", [3, 4])
def test_a_pot_echo_touching_its_weight_is_cut_at_the_dip_between_them(seed: int) -> None:
    touching = [POT_AND_WEIGHT[0], dataclasses.replace(POT_AND_WEIGHT[1], range_m=4.28)]
    (pot, weight), (box,) = _first_object_boxes(touching, seed=seed)
    assert box.y1 <= weight.y0 and iou(box.xyxy, pot.xyxy) > 0.6
    _, (whole,) = _first_object_boxes(touching, seed=seed, split_valley_ratio=0.0)
    assert whole.y1 > weight.y0


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_nearest_echo_wins_only_when_it_lies_just_before_the_best(seed: int) -> None:
    """A pan at 5 m, something else at 4 m on the same bearing: a metre in front is not the pan."""
    objects = [SyntheticObject("pan", 5.0, 10.0, 0.5, 110.0), SyntheticObject("pot", 4.0, 10.0, 0.3, 100.0)]
    (pan, _), (box,) = _first_object_boxes(objects, seed=seed)
    assert iou(box.xyxy, pan.xyxy) > 0.6
    _, (nearest,) = _first_object_boxes(objects, seed=seed, prior_nearest_within_m=None)
    assert iou(nearest.xyxy, pan.xyxy) == 0.0


def test_two_divers_on_one_line_of_sight_get_one_echo_each() -> None:
    """The far diver's echo is the brighter one; each optical box still gets its own diver."""
    geometry, camera = bench_geometry(), bench_camera()
    divers = [
        SyntheticObject("person", 4.0, -3.0, 1.2, 70.0),
        SyntheticObject("person", 5.5, 0.0, 1.2, 220.0),
    ]
    pair = synthetic_pair(divers, geometry, camera, seed=3, seabed_m=None)
    result = transfer(pair.image, geometry, pair.optical_boxes, camera, preset("default"))
    assert [m.reason for m in result.misses] == []
    for detection, truth in zip(result.boxes, pair.truth_boxes, strict=True):
        assert iou(detection.box.xyxy, truth.xyxy) > 0.7


def test_an_echo_that_only_reaches_into_the_band_loses_to_the_one_spanning_it() -> None:
    # A pan, and something small and bright just nearer whose echo pokes into the pan's band.
    objects = [SyntheticObject("pan", 4.3, 10.0, 0.5, 110.0), SyntheticObject("pot", 4.0, 6.6, 0.15, 250.0)]
    (pan, _), (fitted,) = _first_object_boxes(objects, seed=5)
    assert iou(fitted.xyxy, pan.xyxy) > 0.7
    _, (nearest,) = _first_object_boxes(objects, seed=5, band_fit_power=0.0)
    assert iou(nearest.xyxy, pan.xyxy) == 0.0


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


def test_default_keeps_an_echo_going_on_beside_the_band_only_as_a_last_resort() -> None:
    """An object flanked by neighbours looks like a sidelobe arc: boxed only if nothing better is there."""
    image = (np.random.default_rng(0).rayleigh(1.0, (200, 64)) * 8).astype(np.uint8)
    image[100:110, 25:40] = 200  # echo continuing 1.5-3 deg beside the band on both sides
    alone = transfer_azimuths(image, SMALL, [("pot", -3.0, 3.0)], preset("default"))
    assert [d.box.y0 for d in alone.boxes] == [100.0]
    strict = dataclasses.replace(preset("default"), blob_spill_factor=0.0)
    rejected = transfer_azimuths(image, SMALL, [("pot", -3.0, 3.0)], strict)
    assert not rejected.boxes and "continues outside it" in rejected.misses[0].reason
    image[140:150, 29:35] = 200  # a compact echo within the band, further out
    both = transfer_azimuths(image, SMALL, [("pot", -3.0, 3.0)], preset("default"))
    assert [d.box.y0 for d in both.boxes] == [142.0]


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


def test_a_band_just_past_the_sector_edge_searches_the_edge_beams() -> None:
    """Parallax and the frames' time gap can leave an object's echo on the last beams."""
    geometry = bench_geometry()
    image = (np.random.default_rng(0).rayleigh(1.0, geometry.shape) * 8).astype(np.uint8)
    image[400:430, 505:512] = 180  # an echo on the starboard edge (+45 degrees)
    near = transfer_azimuths(image, geometry, [("pot", 46.0, 49.0)], preset("default"))
    assert [tuple(d.box.xyxy) for d in near.boxes] == [(503.0, 400.0, 512.0, 430.0)]
    far = transfer_azimuths(image, geometry, [("pot", 47.5, 52.0)], preset("default"))
    assert not far.boxes and far.misses[0].reason == "outside the sonar field of view"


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
