"""The simulated sonar behaves like a forward-looking sonar, not like shapes pasted on noise."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from app.core.sim.scene import snapshot_of
from app.core.sim.sensors import sonar_geometry
from app.core.sim.sonar import noise_floor, render_sonar
from tests.core.sim.helpers import SMALL, flat_bed, pot_scene


def render(config, snapshot, pose, seed: int = 0, **kwargs):
    return render_sonar(
        snapshot, pose, sonar_geometry(config), config, np.random.default_rng(seed), flat_bed, **kwargs
    )


@pytest.mark.parametrize(("range_m", "bearing_deg"), [(2.5, 0.0), (4.0, 20.0), (3.0, -30.0)])
def test_object_at_known_range_and_bearing_lands_on_its_row_and_column(
    range_m: float, bearing_deg: float
) -> None:
    config = replace(SMALL, water_depth_m=30.0)  # seabed out of reach: the pot alone
    snapshot, pose, _ = pot_scene(config, range_m, bearing_deg)
    frame = render(config, snapshot, pose)
    geometry = sonar_geometry(config)
    assert len(frame.views) == 1
    x0, y0, x1, y1 = frame.views[0].box
    col = float(geometry.x_at_bearing(bearing_deg))
    # No point of the pot is farther than 0.25 m from its centre; the box reaches out to where the
    # echo falls to the background, so a strong echo's pulse smear (a pulse length or two) is in it.
    row_front = float(geometry.y_at_range(range_m - 0.25 - 2 * config.pulse_m))
    row_back = float(geometry.y_at_range(range_m + 0.25 + 2 * config.pulse_m))
    assert x0 <= col <= x1
    assert row_front - 1 <= y0 and y1 <= row_back + 1 and y0 < float(geometry.y_at_range(range_m)) + 1
    # The brightest part of the frame is the pot.
    smooth = frame.image.astype(float)
    peak_row, peak_col = np.unravel_index(np.argmax(smooth), smooth.shape)
    assert x0 - 8 <= peak_col <= x1 + 8 and y0 - 4 <= peak_row <= y1 + 4


def test_sidelobes_ring_on_both_sides_at_the_objects_range() -> None:
    config = replace(SMALL, water_depth_m=30.0)
    snapshot, pose, _ = pot_scene(config, 3.0, 0.0)
    frame = render(config, snapshot, pose, keep_signal=True)
    x0, y0, x1, y1 = (int(v) for v in frame.views[0].box)
    rows = slice(y0, y1)
    signal = frame.signal
    # Echo energy outside the object's columns, at its ranges, on each side, far above the empty rows.
    left = signal[rows, max(x0 - 60, 0) : x0 - 10].mean()
    right = signal[rows, x1 + 10 : x1 + 60].mean()
    empty = signal[y1 + 60 : y1 + 120].mean()
    peak = signal[rows, x0:x1].max()
    assert left > 100 * empty + 1e-9 and right > 100 * empty + 1e-9
    assert left < peak / 20 and right < peak / 20  # sidelobes are weaker than the main lobe
    # The ringing shows in the 8-bit frame too: brighter than noise at the same columns elsewhere.
    image = frame.image.astype(float)
    # (The box already holds the main lobe's spread out to the background level.)
    ring = np.r_[image[rows, max(x0 - 24, 0) : x0 - 2].ravel(), image[rows, x1 + 2 : x1 + 24].ravel()]
    assert ring.mean() > 1.15 * image[y1 + 60 : y1 + 120, max(x0 - 30, 0) : x1 + 30].mean()
    quiet = render(replace(config, sidelobe_db=-45.0), snapshot, pose, keep_signal=True).signal
    assert quiet[rows, x1 + 10 : x1 + 60].mean() < right / 30


def test_objects_cast_shadows_on_the_seabed_behind_them() -> None:
    config = replace(SMALL, water_depth_m=3.5)
    # A pot 2 m below the sonar: the rays it stops would have reached the seabed beyond it.
    snapshot, pose, _ = pot_scene(config, 2.8, 0.0)
    geometry = sonar_geometry(config)
    with_pot = render(config, snapshot, pose, keep_signal=True).signal
    bare = render(config, snapshot_of([]), pose, keep_signal=True).signal
    cols = slice(int(geometry.x_at_bearing(-2.0)), int(geometry.x_at_bearing(2.0)))
    bed_rows = slice(int(geometry.y_at_range(3.8)), int(geometry.y_at_range(5.0)))
    assert bare[bed_rows, cols].mean() > 0
    shadowed = with_pot[bed_rows, cols].mean() / bare[bed_rows, cols].mean()
    side = slice(int(geometry.x_at_bearing(15.0)), int(geometry.x_at_bearing(20.0)))
    lit = with_pot[bed_rows, side].mean() / bare[bed_rows, side].mean()
    assert shadowed < 0.5 and lit > 0.8


def test_near_field_holds_only_noise_and_noise_grows_with_range() -> None:
    config = replace(SMALL, water_depth_m=30.0)
    geometry = sonar_geometry(config)
    snapshot, pose, _ = pot_scene(config, 0.3, 0.0)  # inside the blanked near field
    frame = render(config, snapshot, pose)
    near_rows = int(geometry.y_at_range(config.near_field_m))
    empty = render(config, snapshot_of([]), pose, seed=1)
    assert frame.views == []
    assert abs(frame.image[:near_rows].mean() - empty.image[:near_rows].mean()) < 1.5
    floor = noise_floor(geometry.ranges_m(), config.snr_db, config.range_max_m)
    assert floor[-1] > 1.5 * floor[0]
    far = empty.image[-50:].astype(float)
    assert far.mean() > 1.1 * empty.image[:near_rows].mean()
    # Speckle: the empty frame is grainy, not flat.
    assert far.std() > 0.3 * far.mean()


def test_seabed_shows_as_a_band_of_speckled_returns() -> None:
    config = replace(SMALL, water_depth_m=3.5)
    geometry = sonar_geometry(config)
    snapshot, pose, _ = pot_scene(config, 2.8, 25.0)
    frame = render(replace(config, clutter=2.0), snapshot_of([]), pose, keep_signal=True)
    # Sonar 3 m above the bed looking 45 deg down with a 20 deg beam: the bed fills about 3.7-5.2 m.
    bed_rows = slice(int(geometry.y_at_range(3.9)), int(geometry.y_at_range(4.8)))
    water_rows = slice(int(geometry.y_at_range(1.5)), int(geometry.y_at_range(2.5)))
    assert frame.signal[bed_rows].mean() > 100 * frame.signal[water_rows].mean()
    image = frame.image.astype(float)
    assert image[bed_rows].mean() > 1.5 * image[water_rows].mean()
    assert image[bed_rows].std() > 0.4 * image[bed_rows].mean()  # speckled, not smooth


def test_lower_snr_buries_the_object_deeper_in_noise() -> None:
    config = replace(SMALL, water_depth_m=30.0)
    snapshot, pose, _ = pot_scene(config, 3.0, 0.0)
    loud = render(config, snapshot, pose)
    quiet = render(replace(config, snr_db=10.0), snapshot, pose)
    assert loud.views[0].contrast_db > quiet.views[0].contrast_db + 15


def test_truth_box_holds_the_whole_visible_echo_but_not_a_piece_that_never_stands_out() -> None:
    from app.core.sim.scene import pot
    from app.core.sim.sonar import truth_views

    config = replace(SMALL, water_depth_m=30.0)
    geometry = sonar_geometry(config)
    n_rows, n_beams = geometry.shape
    floor = np.full(n_rows, 1e-3, np.float32)
    spread = np.zeros((n_rows, n_beams), np.float32)
    # One object's hits: a bright core (rows 200-203), a dim tail behind it (rows 204-215) that
    # stays above the background but far below 6 dB over it, and a dim detached piece (rows 260-263).
    rows = np.r_[np.repeat(np.arange(200, 204), 3), np.arange(204, 216), np.arange(260, 264)]
    cols = np.r_[np.tile([120, 121, 122], 4), np.full(12, 121), np.full(4, 121)]
    energy = np.r_[np.full(12, 0.5), np.full(12, 0.008), np.full(4, 0.008)].astype(np.float64)
    ids = np.ones(rows.size, dtype=np.int64)
    views = truth_views(
        snapshot_of([pot(1, np.zeros(3))]),
        geometry,
        config,
        rows * n_beams + cols,
        energy,
        ids,
        np.ones(rows.size, dtype=bool),
        spread,
        spread,
        floor,
    )
    assert len(views) == 1
    _, y0, _, y1 = views[0].box
    assert y0 <= 200 and 215 <= y1 < 240  # the dim tail belongs to the echo; the detached piece does not
