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
    config = replace(SMALL, water_depth_m=30.0, volume_db=-120.0)  # the pot's echo alone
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
    near_rows = int(geometry.y_at_range(config.blanking_m))
    empty = render(config, snapshot_of([]), pose, seed=1)
    assert frame.views == []
    assert abs(frame.image[:near_rows].mean() - empty.image[:near_rows].mean()) < 1.5
    floor = noise_floor(geometry.ranges_m(), config.snr_db, config.range_max_m)
    assert floor[-1] > 1.5 * floor[0]
    far = intensity_of(empty.image[-50:], config)
    assert far.mean() > 1.1 * intensity_of(empty.image[:near_rows], config).mean()
    # Speckle: the empty frame is grainy, not flat (exponential intensity: std about the mean).
    assert far.std() > 0.6 * far.mean()


def test_seabed_shows_as_a_band_of_speckled_returns() -> None:
    config = replace(SMALL, water_depth_m=3.5)
    geometry = sonar_geometry(config)
    snapshot, pose, _ = pot_scene(config, 2.8, 25.0)
    frame = render(replace(config, clutter=2.0), snapshot_of([]), pose, keep_signal=True)
    # Sonar 3 m above the bed looking 45 deg down with a 20 deg beam: the bed fills about 3.7-5.2 m.
    bed_rows = slice(int(geometry.y_at_range(3.9)), int(geometry.y_at_range(4.8)))
    water_rows = slice(int(geometry.y_at_range(1.5)), int(geometry.y_at_range(2.5)))
    # The water in front holds only the weak volume reverberation.
    assert frame.signal[bed_rows].mean() > 10 * frame.signal[water_rows].mean()
    image = intensity_of(frame.image, config)
    assert image[bed_rows].mean() > 3 * image[water_rows].mean()
    assert image[bed_rows].std() > 0.6 * image[bed_rows].mean()  # speckled, not smooth
    silent = render(replace(config, clutter=2.0, volume_db=-120.0), snapshot_of([]), pose, keep_signal=True)
    assert silent.signal[bed_rows].mean() > 100 * silent.signal[water_rows].mean()


def test_lower_snr_buries_the_object_deeper_in_noise() -> None:
    config = replace(SMALL, water_depth_m=30.0)
    snapshot, pose, _ = pot_scene(config, 3.0, 0.0)
    loud = render(config, snapshot, pose)
    quiet = render(replace(config, snr_db=10.0), snapshot, pose)
    assert loud.views[0].contrast_db > quiet.views[0].contrast_db + 15


def insonified_extent(config, center, pose, samples: int = 400) -> tuple[float, float, float, float]:
    """Range and bearing extent of a pot's surface facing the sonar (incidence under 80 deg) inside
    the vertical beam, by sampling the cylinder densely (not with the renderer's rays)."""
    from app.core.sim.sonar import INCIDENCE_MAX_DEG, main_extent_deg

    radius, half_h = 0.2, 0.15
    angle = np.linspace(0, 2 * np.pi, samples, endpoint=False)
    heights = np.linspace(-half_h, half_h, 40)
    side = np.stack(
        [
            np.repeat(radius * np.cos(angle), heights.size),
            np.repeat(radius * np.sin(angle), heights.size),
            np.tile(heights, samples),
        ],
        axis=-1,
    )
    side_n = side * np.array([1.0, 1.0, 0.0]) / radius
    disc = np.sqrt(np.linspace(0, 1, 30))[:, None] * radius
    cap = np.stack([(disc * np.cos(angle)).ravel(), (disc * np.sin(angle)).ravel()], axis=-1)
    points, normals = [side], [side_n]
    for sign in (-1.0, 1.0):
        points.append(np.c_[cap, np.full(len(cap), sign * half_h)])
        normals.append(np.tile([0.0, 0.0, sign], (len(cap), 1)))
    world = np.concatenate(points) + center
    normal = np.concatenate(normals)
    towards = pose.origin - world
    cos_inc = np.einsum("ij,ij->i", normal, towards) / np.linalg.norm(towards, axis=1)
    facing = cos_inc > np.cos(np.radians(INCIDENCE_MAX_DEG))
    local = pose.to_sensor(world[facing])
    ranges = np.linalg.norm(local, axis=1)
    bearings = np.degrees(np.arctan2(local[:, 0], local[:, 1]))
    elevations = np.degrees(np.arcsin(local[:, 2] / ranges))
    inside = np.abs(elevations) <= main_extent_deg(config.vertical_aperture_deg)
    return (
        float(ranges[inside].min()),
        float(ranges[inside].max()),
        float(bearings[inside].min()),
        float(bearings[inside].max()),
    )


@pytest.mark.parametrize(
    ("range_m", "bearing_deg", "elevation_deg"), [(3.0, 0.0, 0.0), (5.0, 25.0, 6.0), (4.0, -8.0, 17.0)]
)
def test_truth_box_is_the_insonified_surface_widened_by_the_resolution(
    range_m: float, bearing_deg: float, elevation_deg: float
) -> None:
    from app.core.sim.sonar import range_resolution_m

    config = replace(SMALL, water_depth_m=30.0, spacing="uniform")
    geometry = sonar_geometry(config)
    snapshot, pose, _ = pot_scene(config, range_m, bearing_deg, elevation_deg)
    view = render(config, snapshot, pose).views[0]
    near, far, left, right = insonified_extent(config, snapshot.objects[0].center, pose)
    half_res = range_resolution_m(config, geometry) / 2
    # The rays sample the surface once per beam and every 0.53 deg of elevation (2.8 cm at 3 m): the
    # extent is right to within that spacing (the far rim is a small corner between rays).
    ray_gap_m = range_m * np.radians(0.53)
    assert view.range_m[0] == pytest.approx(near - half_res, abs=ray_gap_m)
    assert view.range_m[1] == pytest.approx(far + half_res, abs=ray_gap_m)
    spacing_deg = config.sonar_fov_deg / (config.n_beams - 1)
    assert view.bearing_deg[0] == pytest.approx(left - config.beamwidth_deg / 2, abs=spacing_deg)
    assert view.bearing_deg[1] == pytest.approx(right + config.beamwidth_deg / 2, abs=spacing_deg)
    x0, y0, x1, y1 = view.box
    assert x0 == pytest.approx(float(geometry.x_at_bearing(view.bearing_deg[0])), abs=0.01)
    assert y1 == pytest.approx(float(geometry.y_at_range(view.range_m[1])), abs=0.01)


def test_truth_does_not_depend_on_noise_speckle_or_sidelobes() -> None:
    config = replace(SMALL, water_depth_m=30.0)
    snapshot, pose, _ = pot_scene(config, 4.0, -10.0)
    boxes = [
        render(c, snapshot, pose).views[0].box
        for c in (
            config,
            replace(config, snr_db=18.0),
            replace(config, sidelobe_db=-13.3),
            replace(config, speckle_looks=4, beam_ripple_db=3.0),
        )
    ]
    assert all(box == boxes[0] for box in boxes)
    # Another ping of the same scene (other ray jitter) gives the same box to within a pixel.
    other = render(config, snapshot, pose, seed=5).views[0].box
    assert np.abs(np.subtract(other, boxes[0])).max() <= 1.0


def test_an_object_partly_hidden_behind_another_is_boxed_by_its_visible_part() -> None:
    from app.core.sim.scene import pot

    config = replace(SMALL, water_depth_m=30.0)
    near_pot = pot_scene(config, 3.0, 0.0)[0].objects[0]
    far_center = pot_scene(config, 5.0, 3.0)[0].objects[0].center
    far_pot = pot(2, far_center)
    _, pose, _ = pot_scene(config, 3.0, 0.0)
    alone = render(config, snapshot_of([far_pot]), pose).views[0]
    both = {v.object_id: v for v in render(config, snapshot_of([near_pot, far_pot]), pose).views}
    # The near pot spans about +-3.8 deg: it hides the far pot's port half.
    assert both[2].bearing_deg[1] == pytest.approx(alone.bearing_deg[1], abs=0.3)
    assert both[2].bearing_deg[0] > alone.bearing_deg[0] + 1.5
    assert both[2].bearing_deg[0] == pytest.approx(both[1].bearing_deg[1] - config.beamwidth_deg, abs=0.6)


def test_objects_outside_the_vertical_beam_or_inside_the_blanking_have_no_truth() -> None:
    config = replace(SMALL, water_depth_m=30.0)
    # At the beam's upper edge (22 deg: 9 dB down) a pot still shows; far above it, it does not.
    edge = pot_scene(config, 3.0, 0.0, elevation_deg=22.0)
    assert len(render(config, edge[0], edge[1]).views) == 1
    high = pot_scene(config, 3.0, 0.0, elevation_deg=40.0)
    assert render(config, high[0], high[1]).views == []
    close = pot_scene(config, 0.9, 0.0)
    assert len(render(replace(config, blanking_m=0.3), close[0], close[1]).views) == 1
    blanked = render(replace(config, blanking_m=1.5), close[0], close[1])
    assert blanked.views == []
    geometry = sonar_geometry(config)
    rows = slice(int(geometry.y_at_range(0.5)), int(geometry.y_at_range(1.3)))
    empty = render(replace(config, blanking_m=1.5), snapshot_of([]), close[1], seed=1)
    # Inside the blanking the pot's echo is gone: that band holds the same noise as an empty frame.
    assert abs(blanked.image[rows].astype(float).mean() - empty.image[rows].astype(float).mean()) < 1.0


def intensity_of(image: np.ndarray, config) -> np.ndarray:
    """Intensity behind the display's 8-bit values (its gamma and gain undone)."""
    from app.core.sim.sonar import from_display

    return from_display(image, config)


def half_width(profile: np.ndarray) -> float:
    """Lag (interpolated) where a normalised autocorrelation first falls to 0.5."""
    for k in range(1, profile.size):
        if profile[k] < 0.5:
            return k - 1 + (profile[k - 1] - 0.5) / (profile[k - 1] - profile[k])
    return float(profile.size)


def autocorrelation(field: np.ndarray) -> np.ndarray:
    centred = field - field.mean(axis=1, keepdims=True)
    power = np.abs(np.fft.fft2(centred, s=(2 * field.shape[0], 2 * field.shape[1]))) ** 2
    corr = np.real(np.fft.ifft2(power))
    return corr / corr[0, 0]


def test_speckle_is_rayleigh_and_correlated_over_one_resolution_cell() -> None:
    from app.core.sim.sonar import main_lobe_cols

    # 512 beams over 90 deg: a 1 deg beam spans 6.3 columns; a 5 cm pulse spans 3.7 rows of 1.33 cm.
    config = replace(
        SMALL,
        n_beams=512,
        n_ranges=1500,
        range_max_m=20.0,
        pulse_m=0.05,
        water_depth_m=40.0,
        beam_ripple_db=0,
    )
    _, pose, _ = pot_scene(config, 3.0, 0.0)
    image = render(config, snapshot_of([]), pose, seed=3).image
    field = intensity_of(image[100:1400, 128:384], config)
    ratio = field / field.mean(axis=1, keepdims=True)
    amplitude = np.sqrt(ratio)
    # Fully developed speckle: exponential intensity, Rayleigh amplitude (std/mean 0.523).
    assert amplitude.std() / amplitude.mean() == pytest.approx(0.523, abs=0.04)
    assert (ratio**2).mean() == pytest.approx(2.0, abs=0.25)
    corr = autocorrelation(field)
    # For a Gaussian-like cell the intensity correlation is sqrt(2) wider than the cell.
    across = 2 * half_width(corr[0, :40]) / main_lobe_cols(config)
    along = 2 * half_width(corr[:40, 0]) / (config.pulse_m / (20.0 / 1499))
    assert 1.0 < across < 1.8 and 1.0 < along < 1.8
    looks = render(replace(config, speckle_looks=4), snapshot_of([]), pose, seed=3).image
    smooth = np.sqrt(intensity_of(looks[100:1400, 128:384], config))
    assert smooth.std() / smooth.mean() < 0.35


def test_noise_floor_varies_across_beams_with_the_receiver_gain() -> None:
    from app.core.sim.sonar import beam_gain

    def measured_db(config) -> np.ndarray:
        _, pose, _ = pot_scene(config, 3.0, 0.0)
        frames = [
            intensity_of(render(config, snapshot_of([]), pose, seed=s).image, config)[40:] for s in range(6)
        ]
        per_beam = np.mean([f / f.mean(axis=1, keepdims=True) for f in frames], axis=(0, 1))
        return 10 * np.log10(per_beam / per_beam.mean())

    edges_only = replace(SMALL, water_depth_m=40.0, edge_loss_db=3.0, beam_ripple_db=0.0)
    profile = measured_db(edges_only)
    # 3 dB down at the sector's edges, quadratic in bearing: the outer 12 of 256 beams about 2.5 dB.
    assert np.r_[profile[:12], profile[-12:]].mean() < profile[100:156].mean() - 2.0
    ripple_only = replace(edges_only, edge_loss_db=0.0, beam_ripple_db=1.0)
    ripple = measured_db(ripple_only)
    assert 0.7 < ripple.std() < 1.3
    assert np.corrcoef(ripple, 10 * np.log10(beam_gain(ripple_only)))[0, 1] > 0.8
    # The ripple is a property of the unit: the same in every ping of a survey, another in another.
    assert not np.allclose(beam_gain(ripple_only), beam_gain(replace(ripple_only, seed=1)))
    assert np.allclose(beam_gain(replace(ripple_only, beam_ripple_db=0.0)), 1.0)


def test_the_water_column_reverberates_up_to_the_first_hit_and_not_behind_objects() -> None:
    config = replace(SMALL, water_depth_m=30.0)
    geometry = sonar_geometry(config)
    snapshot, pose, _ = pot_scene(config, 3.0, 0.0)
    rows = slice(int(geometry.y_at_range(1.0)), int(geometry.y_at_range(2.5)))
    loud = render(replace(config, volume_db=-20.0), snapshot_of([]), pose, keep_signal=True).signal
    quiet = render(replace(config, volume_db=-40.0), snapshot_of([]), pose, keep_signal=True).signal
    # After the TVG the reverberation of open water is level with range but for a gentle trend,
    # and at 3 m it sits at volume_db below a broadside pot.
    assert loud[rows].mean() == pytest.approx(100 * quiet[rows].mean(), rel=0.05)
    at_3m = int(geometry.y_at_range(3.0))
    level = loud[at_3m - 3 : at_3m + 3, 64:192].mean() / beam_gain_mean(config)
    assert 10 * np.log10(level) == pytest.approx(-20.0, abs=1.5)
    # The pot stops the rays that reach it: the water behind it in its beams is silent.
    with_pot = render(replace(config, volume_db=-20.0), snapshot, pose, keep_signal=True).signal
    behind = slice(int(geometry.y_at_range(3.8)), int(geometry.y_at_range(5.0)))
    cols = slice(int(geometry.x_at_bearing(-1.5)), int(geometry.x_at_bearing(1.5)))
    side = slice(int(geometry.x_at_bearing(20.0)), int(geometry.x_at_bearing(25.0)))
    assert with_pot[behind, cols].mean() < 0.75 * with_pot[behind, side].mean()
    # In the 8-bit frame the reverberation lifts the background over the noise floor.
    image_loud = render(replace(config, volume_db=-20.0), snapshot_of([]), pose).image[rows]
    image_quiet = render(replace(config, volume_db=-120.0), snapshot_of([]), pose).image[rows]
    assert image_loud.mean() > 1.3 * image_quiet.mean()


def beam_gain_mean(config) -> float:
    from app.core.sim.sonar import beam_gain

    return float(beam_gain(config)[64:192].mean())


def test_the_display_gamma_compresses_speckle_and_the_gain_sets_the_background_level() -> None:
    from app.core.sim.sonar import from_display, to_display

    config = replace(SMALL, water_depth_m=40.0, beam_ripple_db=0.0, edge_loss_db=0.0)
    _, pose, _ = pot_scene(config, 3.0, 0.0)

    def background(**changes) -> np.ndarray:
        c = replace(config, **changes)
        image = render(c, snapshot_of([]), pose, seed=2).image[100:500].astype(float)
        return image / image.mean(axis=1, keepdims=True)

    # Linear amplitude: Rayleigh (std/mean 0.52); gamma 0.5: amplitude ** 0.5, std/mean 0.28.
    assert background(display_gamma=1.0, display_top_db=-20.0).std() == pytest.approx(0.52, abs=0.04)
    assert background(display_gamma=0.5).std() == pytest.approx(0.28, abs=0.03)
    # 12 dB more display gain at gamma 0.5 lifts the 8-bit background by 10 ** (12 / 40) = 2.
    base = render(config, snapshot_of([]), pose, seed=2).image[100:500].mean()
    brighter = render(
        replace(config, display_top_db=config.display_top_db - 12), snapshot_of([]), pose, seed=2
    )
    brighter = brighter.image
    assert brighter[100:500].mean() / base == pytest.approx(2.0, rel=0.05)
    # The mapping inverts below saturation.
    intensity = np.array([1e-4, 1e-3, 0.01, 0.1])
    assert from_display(to_display(intensity, config), config) == pytest.approx(intensity, rel=0.1)


def test_range_averaging_smooths_speckle_and_lengthens_its_grain_in_range() -> None:
    config = replace(SMALL, water_depth_m=40.0, beam_ripple_db=0.0, volume_db=-120.0)
    _, pose, _ = pot_scene(config, 3.0, 0.0)

    def stats(c) -> tuple[float, float]:
        field = intensity_of(render(c, snapshot_of([]), pose, seed=4).image[60:560], c)
        ratio = field / field.mean(axis=1, keepdims=True)
        return float(ratio.std()), 2 * half_width(autocorrelation(field)[:40, 0])

    cv_single, grain_single = stats(config)
    # Averaging over 10 cm = 6 bins of 1.67 cm, 4 pulse lengths: a few independent looks.
    cv_avg, grain_avg = stats(replace(config, range_average_m=0.1))
    assert cv_single == pytest.approx(1.0, abs=0.12)
    assert cv_avg < 0.65 * cv_single
    assert grain_avg > 2.5 * grain_single


def two_plate_object(config, weak_mu: float):
    """One object of two plates at bearing 0, each rising away from the sonar at 30 deg to the line
    of sight (faces at 60 deg incidence): a strong one at 2.8-3.2 m and a second one at 3.4-3.9 m
    of reflectivity ``weak_mu``."""
    from app.core.sim.scene import SceneObject, _prim
    from app.core.sim.sensors import sonar_pose
    from tests.core.sim.helpers import auv_pose

    sensor = sonar_pose(config, auv_pose())
    forward, up = sensor.rotation[:, 1], sensor.rotation[:, 2]
    along = np.cos(np.radians(30)) * forward + np.sin(np.radians(30)) * up
    normal = -np.sin(np.radians(30)) * forward + np.cos(np.radians(30)) * up
    across = np.cross(along, normal)
    rotation = np.column_stack([across, along, normal])
    parts = []
    for start_m, stop_m, lift_deg, mu in ((2.8, 3.2, 0.0, 1.0), (3.4, 3.9, 6.0, weak_mu)):
        middle_m = (start_m + stop_m) / 2
        lift = np.radians(lift_deg)
        centre = sensor.origin + middle_m * (np.cos(lift) * forward + np.sin(lift) * up)
        half_len = (stop_m - start_m) / 2 / np.cos(np.radians(30))
        parts.append(_prim("box", centre, rotation, (0.12, half_len, 0.01), 1, mu, 0.0, (0.5, 0.5, 0.5)))
    return SceneObject(1, "pot", parts[0].center, tuple(parts)), sensor


def test_a_part_of_an_object_that_echoes_below_the_background_is_not_boxed() -> None:
    config = replace(SMALL, water_depth_m=30.0)
    weak, pose = two_plate_object(config, weak_mu=0.001)
    strong, _ = two_plate_object(config, weak_mu=0.8)
    only_front = render(config, snapshot_of([weak]), pose).views[0]
    both = render(config, snapshot_of([strong]), pose).views[0]
    # The far plate returns 30 dB less than the near one, below the reverberation and noise there:
    # a labeller sees the near plate only, and the box ends with it (plus half the resolution).
    assert only_front.range_m[1] < 3.3
    assert both.range_m[1] > 3.8
    assert only_front.range_m[0] == pytest.approx(both.range_m[0], abs=0.02)
