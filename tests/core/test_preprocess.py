"""Preprocessing stages of paper III.B, and the fast diffusion's equivalence with the reference."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from app.core.bench import SyntheticObject, bench_camera, bench_geometry, synthetic_pair
from app.core.errors import InputError
from app.core.geometry import SonarGeometry, bearing_table_deg
from app.core.params import preset
from app.core.preprocess import (
    STAGES,
    background_rows,
    brighten,
    close,
    diffuse_fast,
    diffuse_reference,
    preprocess,
)
from app.core.transfer import transfer

SMALL = SonarGeometry(0.0, 10.0, 200, bearing_table_deg(60, 64, "uniform"))


def _scene(seed: int = 0) -> tuple[np.ndarray, list]:
    objects = [
        SyntheticObject("person", 4.0, -15.0, 1.2, 140.0),
        SyntheticObject("pot", 3.0, 12.0, 0.4, 160.0),
    ]
    pair = synthetic_pair(objects, bench_geometry(), bench_camera(), seed=seed)
    return pair.image, pair.optical_boxes


def test_every_stage_is_a_uint8_image_of_the_frame_shape() -> None:
    image, _ = _scene()
    stages = preprocess(image, bench_geometry(), preset("paper"))
    for name in STAGES:
        stage = stages.get(name)
        assert stage.dtype == np.uint8 and stage.shape == image.shape, name
    assert set(np.unique(stages.binarised)) <= {0, 255}
    assert set(np.unique(stages.closed)) <= {0, 255}
    with pytest.raises(InputError):
        stages.get("sharpened")


def test_brightness_and_contrast_follow_the_documented_formula() -> None:
    image = np.array([[0, 10, 20, 200]], dtype=np.uint8)
    out = brighten(image, preset("paper"))
    bright = np.clip(np.rint(image * 1.5), 0, 255)
    mean = bright.mean()
    expected = np.clip(np.rint(mean + 1.5 * (bright - mean)), 0, 255)
    assert out.tolist() == expected.astype(np.uint8).tolist()
    # Brighter values are pushed up, the darkest down, and 255 clips.
    assert out[0, 3] == 255 and out[0, 0] == 0


def test_background_is_taken_from_ranges_below_04_m() -> None:
    geometry = bench_geometry()
    rows = background_rows(geometry, preset("paper"))
    assert geometry.ranges_m()[rows - 1] < 0.4 <= geometry.ranges_m()[rows]
    far = SonarGeometry(3.0, 20.0, 500, bearing_table_deg(30, 48, "uniform"))
    assert background_rows(far, preset("paper")) >= 2  # falls back to the nearest 0.4 m


def test_fast_diffusion_equals_the_numpy_reference() -> None:
    image, _ = _scene(1)
    params = dataclasses.replace(preset("paper"), diffusion_iterations=6)
    reference = diffuse_reference(image, params)
    fast = diffuse_fast(image, params)
    assert np.max(np.abs(reference - fast)) < 1e-3
    rational = dataclasses.replace(params, diffusion_conduction="rational")
    assert np.max(np.abs(diffuse_reference(image, rational) - diffuse_fast(image, rational))) < 1e-3


# Only presets that diffuse: `default` runs no Perona-Malik, so it could not tell the two apart.
DIFFUSING = {
    "paper": preset("paper"),
    "paper-rational-geometric": dataclasses.replace(
        preset("paper"), diffusion_conduction="rational", mapping="geometric", diffusion_iterations=4
    ),
}


@pytest.mark.parametrize("name", sorted(DIFFUSING))
def test_row_restricted_fast_path_gives_the_same_boxes_as_the_reference(name: str) -> None:
    geometry, camera = bench_geometry(), bench_camera()
    found = 0
    for seed in range(3):
        image, boxes = _scene(seed)
        fast = dataclasses.replace(DIFFUSING[name], diffusion_method="fast")
        slow = dataclasses.replace(DIFFUSING[name], diffusion_method="reference")
        stages_fast = preprocess(image, geometry, fast)
        stages_slow = preprocess(image, geometry, slow)
        differing = np.count_nonzero(stages_fast.binarised != stages_slow.binarised)
        assert differing <= 1e-5 * image.size  # float rounding may flip a pixel on its threshold
        result_fast = transfer(image, geometry, boxes, camera, fast, stages=stages_fast)
        result_slow = transfer(image, geometry, boxes, camera, slow, stages=stages_slow)
        assert [d.box for d in result_fast.boxes] == [d.box for d in result_slow.boxes]
        assert [m.reason for m in result_fast.misses] == [m.reason for m in result_slow.misses]
        found += len(result_fast.boxes)
        # The diffusion did something the boxes depend on (else the comparison proves nothing).
        assert np.any(stages_slow.diffused != stages_slow.brightened)
    assert found >= 1


def test_full_diffusion_for_display_shows_every_row_diffused_and_changes_no_binarised_pixel() -> None:
    """The review page asks for the whole frame diffused: the rows the fast path skips look
    smoothed there (a reviewer sees no raw stripes), and no binarised or closed pixel moves."""
    rng = np.random.default_rng(2)
    image = rng.integers(5, 25, bench_geometry().shape).astype(np.uint8)  # a quiet frame ...
    image[700:760, 200:240] = 220  # ... with one object
    params = preset("paper")
    restricted = preprocess(image, bench_geometry(), params)
    full = preprocess(image, bench_geometry(), params, full_diffusion=True)
    skipped = np.all(restricted.diffused == restricted.brightened, axis=1)
    assert skipped.sum() > 100  # the fast path left these rows undiffused
    assert np.all(np.any(full.diffused[skipped] != full.brightened[skipped], axis=1))
    assert full.binarised.any()
    assert np.array_equal(restricted.binarised, full.binarised)
    assert np.array_equal(restricted.closed, full.closed)


def test_deringing_keeps_the_object_and_drops_its_sidelobes() -> None:
    image = np.full((200, 64), 5, np.uint8)
    image[100:110, 30:36] = 200  # the object
    image[100:110, :30] = 40  # ringing at the same range on both sides
    image[100:110, 36:] = 40
    stages = preprocess(image, SMALL, preset("paper"))
    assert stages.binarised[100:110, 30:36].all()
    assert not stages.binarised[100:110, :28].any()
    assert not stages.binarised[:95].any()


def test_closing_joins_nearby_returns() -> None:
    image = np.full((200, 64), 5, np.uint8)
    # Narrow returns: the row test (mean + 1.5 sigma) drops objects covering a third of a row.
    image[100:104, 28:34] = 200
    image[110:114, 28:34] = 200  # 6 empty rows apart, less than the 18 px kernel
    stages = preprocess(image, SMALL, dataclasses.replace(preset("paper"), diffusion_iterations=0))
    assert not stages.binarised[106, 30]
    assert stages.closed[106, 30] == 255


@pytest.mark.parametrize(("rows", "cols"), [(18, 18), (5, 4), (3, 3), (1, 6)])
def test_closing_keeps_regions_where_they_are_even_with_an_even_kernel(rows: int, cols: int) -> None:
    """OpenCV anchors an even kernel off-centre: MORPH_CLOSE moved every region by one pixel."""
    image = np.zeros((80, 60), np.uint8)
    image[30:40, 20:26] = 255
    image[50, 40] = 255
    closed = close(image, rows, cols)
    assert np.array_equal(closed, image)  # closing an isolated rectangle or point changes nothing
    opencv = cv2.morphologyEx(image, cv2.MORPH_CLOSE, np.ones((rows, cols), np.uint8))
    assert np.array_equal(opencv, image) == (rows % 2 == 1 and cols % 2 == 1)  # what was fixed
    image[30:40, 28:30] = 255  # a 2-column gap: closed when cols > 2, symmetric about it
    joined = close(image, rows, cols)
    ys, xs = np.nonzero(joined[25:45, 15:35])
    assert (ys.min() + 25, ys.max() + 25, xs.min() + 15, xs.max() + 15) == (30, 39, 20, 29)


@pytest.mark.parametrize("value", [0, 128, 255])
def test_constant_frame_gives_no_occupancy_and_says_why(value: int) -> None:
    image = np.full((200, 64), value, np.uint8)
    stages = preprocess(image, SMALL, preset("paper"))
    assert not stages.binarised.any()
    assert stages.note and "constant" in stages.note


@pytest.mark.parametrize(
    ("image", "needle"),
    [
        (np.zeros((200, 64), np.uint16), "not 8-bit"),
        (np.zeros((200, 64, 3), np.uint8), "channels"),
        (np.zeros((199, 64), np.uint8), "sonar.json declares 64 beams"),
        (np.zeros((200, 65), np.uint8), "65x200"),
    ],
)
def test_images_that_do_not_fit_are_refused_clearly(image: np.ndarray, needle: str) -> None:
    with pytest.raises(InputError, match=needle):
        preprocess(image, SMALL, preset("default"))


def test_tiny_frames_do_not_crash() -> None:
    geometry = SonarGeometry(0.0, 1.0, 2, np.array([-1.0, 1.0]))
    stages = preprocess(np.array([[0, 255], [255, 0]], np.uint8), geometry, preset("default"))
    assert stages.closed.shape == (2, 2)
