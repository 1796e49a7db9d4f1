"""Forward-looking-sonar image formation (see docs/simulator.md for the model and its sources).

Rays fan out over every beam and a set of elevations; the first hit of each ray returns an echo
whose strength depends on material, incidence and the vertical beam pattern. Echoes of all
elevations add up in their (range, beam) cell, the pulse spreads them along range, the beam
pattern's sidelobes spread them across beams at the same range, then speckle and a
range-dependent noise floor make the 8-bit polar frame. The near field holds noise only.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
import scipy.fft

from app.core.geometry import SonarGeometry
from app.core.preprocess import grown_from_seeds
from app.core.sim.config import SimConfig
from app.core.sim.raycast import Primitive, cast
from app.core.sim.scene import CLUTTER_ID, Snapshot
from app.core.sim.sensors import SensorPose

BedValue = Callable[[np.ndarray, np.ndarray], np.ndarray]

SEABED_REFLECTIVITY = 0.004
SURFACE_REFLECTIVITY = 0.10
# Vertical sidelobes never vanish completely; the surface and nadir seabed arrive through them.
VERTICAL_FLOOR_DB = -35.0
ABSORPTION_DB_PER_M = 0.1
# Chosen so that a pot broadside at 3 m peaks near intensity 1 (see calibrate_object_gain in the tests).
OBJECT_GAIN = 2.2
DISPLAY_GAIN = 280.0
REFERENCE_RANGE_M = 3.0
# Truth boxes: an object shows where its own echo is 6 dB over the background at that range, and
# its box reaches out to where its echo falls to the background's level (0 dB).
STRONG_RATIO = 4.0
EDGE_RATIO = 1.0


@dataclass(frozen=True)
class SonarView:
    """A labelled object's own returns: its truth box and how strongly it shows."""

    object_id: int
    box: tuple[float, float, float, float]
    cells: int
    contrast_db: float
    range_m: tuple[float, float]
    bearing_deg: tuple[float, float]


@dataclass(frozen=True)
class SonarFrame:
    image: np.ndarray
    views: list[SonarView]
    signal: np.ndarray | None = None


def noise_floor(ranges_m: np.ndarray, snr_db: float, range_max_m: float) -> np.ndarray:
    """Mean noise intensity per range: lowest in the near field, rising gently with range (as after TVG)."""

    def shape(r: np.ndarray | float) -> np.ndarray:
        return 0.6 + 0.4 * np.minimum(np.asarray(r, dtype=np.float64) / range_max_m, 1.0) ** 1.5

    return 10 ** (-snr_db / 10) * shape(ranges_m) / shape(REFERENCE_RANGE_M)


@lru_cache(maxsize=8)
def elevation_grid(config: SimConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Elevation cell edges (deg), each cell's weight for its width, and which cells are finely sampled.

    The fine part spans the vertical beam down to its sidelobe floor; beyond it a few coarse rays
    carry the floor (they bring the surface and the seabed below the vehicle).
    """
    extent = main_extent_deg(config.vertical_aperture_deg)
    main = np.linspace(-extent, extent, config.elevation_samples + 1)
    side_count = max(4, config.elevation_samples // 8)
    lower = np.linspace(-85.0, -extent, side_count + 1)
    upper = np.linspace(extent, 85.0, side_count + 1)
    edges = np.concatenate([lower[:-1], main, upper[1:]])
    widths = np.diff(edges)
    weights = widths / (main[1] - main[0])
    inside = np.zeros(widths.size, dtype=bool)
    inside[side_count : side_count + config.elevation_samples] = True
    return edges, weights, inside


def main_extent_deg(aperture_deg: float) -> float:
    """Elevation at which the vertical pattern reaches its floor."""
    return aperture_deg * math.sqrt(-VERTICAL_FLOOR_DB / 10 * math.log(10) / (4 * math.log(2)))


def vertical_pattern(elevation_deg: np.ndarray, aperture_deg: float) -> np.ndarray:
    """Two-way intensity weight of the vertical beam: a shaded (low-sidelobe) array's Gaussian-like
    main lobe whose half-power width is the aperture, over a sidelobe floor."""
    lobe = np.exp(-4 * math.log(2) * (np.asarray(elevation_deg) / aperture_deg) ** 2)
    return np.maximum(lobe, 10 ** (VERTICAL_FLOOR_DB / 10))


def main_lobe_cols(config: SimConfig) -> float:
    """Half-power width of a beam, in columns (at the centre for uniform spacing)."""
    beams = config.n_beams
    if config.spacing == "sine":
        step = 2 * math.sin(math.radians(config.sonar_fov_deg / 2)) / (beams - 1)
        width_cols = math.sin(math.radians(config.beamwidth_deg)) / step
    else:
        width_cols = config.beamwidth_deg / (config.sonar_fov_deg / (beams - 1))
    return max(width_cols, 1.0)


@lru_cache(maxsize=8)
def azimuth_kernel_fft(config: SimConfig, n_fft: int) -> np.ndarray:
    """Spectrum of the across-beam point-spread function: main lobe plus sidelobes (the ringing)."""
    beams = config.n_beams
    width_cols = main_lobe_cols(config)
    offsets = np.arange(-(beams - 1), beams)
    x = 0.886 * offsets / width_cols
    kernel = np.sinc(x) ** 2
    # A uniform aperture's first sidelobe is -13.3 dB; sidelobe_db rescales all of them.
    kernel[np.abs(x) > 1.0] *= 10 ** ((config.sidelobe_db + 13.26) / 10)
    kernel /= kernel.sum()
    padded = np.zeros(n_fft)
    padded[:beams] = kernel[beams - 1 :]
    padded[n_fft - beams + 1 :] = kernel[: beams - 1]
    return scipy.fft.rfft(padded).astype(np.complex64)


def beam_window(
    pose: SensorPose, prim: Primitive, bearings_deg: np.ndarray, elevation_edges: np.ndarray
) -> tuple[int, int, int, int] | None:
    """Elevation rows and beam columns of the ray grid whose rays can reach the bounding sphere."""
    offset = (prim.center - pose.origin) @ pose.rotation
    distance = float(np.linalg.norm(offset))
    radius = prim.bounding_radius
    n_rows, n_cols = elevation_edges.size - 1, bearings_deg.size
    if distance <= radius * 1.05:
        return (0, n_rows, 0, n_cols)
    spread_deg = math.degrees(math.asin(radius / distance))
    elevation = math.degrees(math.asin(offset[2] / distance))
    lo, hi = elevation - spread_deg, elevation + spread_deg
    r0 = int(np.searchsorted(elevation_edges, lo, side="right")) - 1
    r1 = int(np.searchsorted(elevation_edges, hi, side="left")) + 1
    r0, r1 = max(r0, 0), min(r1, n_rows)
    if r1 <= r0:
        return None
    # At elevation phi a cone of half-angle a spans bearings +- asin(sin a / cos phi).
    worst = max(abs(lo), abs(hi))
    if worst >= 89.0 or lo <= -89.0:
        return (r0, r1, 0, n_cols)
    ratio = math.sin(math.radians(spread_deg)) / math.cos(math.radians(worst))
    if ratio >= 1.0:
        return (r0, r1, 0, n_cols)
    half_deg = math.degrees(math.asin(ratio))
    bearing = math.degrees(math.atan2(offset[0], offset[1]))
    c0 = int(np.searchsorted(bearings_deg, bearing - half_deg)) - 2
    c1 = int(np.searchsorted(bearings_deg, bearing + half_deg)) + 2
    c0, c1 = max(c0, 0), min(c1, n_cols)
    if c1 <= c0:
        return None
    return (r0, r1, c0, c1)


def render_sonar(
    snapshot: Snapshot,
    pose: SensorPose,
    geometry: SonarGeometry,
    config: SimConfig,
    rng: np.random.Generator,
    bed_value: BedValue,
    *,
    snr_db: float | None = None,
    keep_signal: bool = False,
) -> SonarFrame:
    """Render one 8-bit polar frame (row 0 = range_min_m) and each labelled object's truth box."""
    snr_db = config.snr_db if snr_db is None else snr_db
    n_rows, n_beams = geometry.shape
    bearings = geometry.bearings_deg
    edges, width_weights, inside_main = elevation_grid(config)
    n_elev = edges.size - 1

    # Stratified jitter: each ray falls somewhere inside its elevation cell and its beam.
    elevation = edges[:-1, None] + rng.random((n_elev, n_beams)) * np.diff(edges)[:, None]
    beam_width = np.gradient(bearings)
    bearing = bearings[None, :] + (rng.random((n_elev, n_beams)) - 0.5) * beam_width[None, :]
    el_rad, be_rad = np.radians(elevation), np.radians(bearing)
    dirs_sensor = np.stack(
        [np.cos(el_rad) * np.sin(be_rad), np.cos(el_rad) * np.cos(be_rad), np.sin(el_rad)], axis=-1
    )
    dirs = dirs_sensor @ pose.rotation.T
    prims = list(snapshot.primitives)
    windows = [beam_window(pose, p, bearings, edges) for p in prims]
    hits = cast(pose.origin, dirs, prims, windows, seabed_z=-config.water_depth_m)

    range_m = hits.t
    valid = np.isfinite(range_m) & (range_m >= config.near_field_m) & (range_m <= geometry.range_max_m)
    cos_inc = np.clip(-np.einsum("...i,...i->...", dirs, hits.normal), 0.0, 1.0)
    strength = np.zeros_like(range_m)
    bed = valid & (hits.object_id == -1)
    points = pose.origin + dirs * np.where(np.isfinite(range_m), range_m, 0.0)[..., None]
    bed_mu = SEABED_REFLECTIVITY * (1.0 + config.clutter)
    strength[bed] = bed_mu * bed_value(points[..., 0][bed], points[..., 1][bed]) * cos_inc[bed] ** 2
    surface = valid & (hits.object_id == -2)
    strength[surface] = SURFACE_REFLECTIVITY * cos_inc[surface]
    on_prim = valid & (hits.prim_index >= 0)
    prim_mu = np.array([p.sonar_reflectivity for p in prims] + [0.0])
    prim_spec = np.array([p.specular for p in prims] + [0.0])
    index = hits.prim_index[on_prim]
    cos_p = cos_inc[on_prim]
    # Diffuse (Lambert) part plus a specular glint where a facet faces the sonar.
    strength[on_prim] = OBJECT_GAIN * prim_mu[index] * (0.6 * cos_p + prim_spec[index] * cos_p**40)

    weight = vertical_pattern(elevation, config.vertical_aperture_deg) * width_weights[:, None]
    gain = np.where(valid, range_m / REFERENCE_RANGE_M, 0.0)  # residual TVG for cell-summed returns
    gain *= 10 ** (-2 * ABSORPTION_DB_PER_M * np.where(valid, range_m, 0.0) / 10)
    energy = strength * weight * gain

    row_f = np.where(valid, (range_m - geometry.range_min_m) / geometry.range_step_m, 0.0)
    row0 = np.floor(row_f).astype(np.int64)
    frac = row_f - row0
    cols = np.broadcast_to(np.arange(n_beams), range_m.shape)
    deposit = valid & (energy > 0)
    flat0 = (np.clip(row0, 0, n_rows - 1) * n_beams + cols)[deposit]
    flat1 = (np.clip(row0 + 1, 0, n_rows - 1) * n_beams + cols)[deposit]
    e = energy[deposit]
    f = frac[deposit]
    cells = n_rows * n_beams
    signal = (
        np.bincount(flat0, weights=e * (1 - f), minlength=cells)
        + np.bincount(flat1, weights=e * f, minlength=cells)
    ).reshape(n_rows, n_beams)
    object_ids = hits.object_id[deposit]
    main_lobe = np.broadcast_to(inside_main[:, None], range_m.shape)[deposit]

    # Range spread by the pulse (Gaussian with FWHM = pulse length).
    sigma_rows = config.pulse_m / 2.355 / geometry.range_step_m
    pulsed: np.ndarray = signal.astype(np.float32)
    if sigma_rows > 0.3:
        ksize = 2 * int(math.ceil(3 * sigma_rows)) + 1
        pulsed = cv2.GaussianBlur(
            pulsed, (1, ksize), sigmaX=0, sigmaY=sigma_rows, borderType=cv2.BORDER_CONSTANT
        )
    # Across-beam point-spread function with sidelobes, applied to the rows that hold echoes.
    busy = np.flatnonzero(pulsed.max(axis=1) > 1e-7)
    spread = np.zeros_like(pulsed)
    if busy.size:
        n_fft = int(2 ** math.ceil(math.log2(2 * n_beams)))
        spectrum = scipy.fft.rfft(pulsed[busy], n=n_fft, axis=1) * azimuth_kernel_fft(config, n_fft)[None, :]
        spread[busy] = np.maximum(scipy.fft.irfft(spectrum, n=n_fft, axis=1)[:, :n_beams], 0.0)

    ranges = geometry.ranges_m().astype(np.float32)
    floor = noise_floor(ranges, snr_db, geometry.range_max_m).astype(np.float32)
    # Fully developed speckle: the coherent sum of echo and noise has exponentially distributed intensity.
    speckle = rng.standard_exponential((n_rows, n_beams), dtype=np.float32)
    intensity = (spread + floor[:, None]) * speckle
    amplitude = cv2.sqrt(intensity)
    image = np.clip(amplitude * DISPLAY_GAIN + 0.5, 0, 255).astype(np.uint8)

    views = truth_views(snapshot, geometry, config, flat0, e, object_ids, main_lobe, pulsed, spread, floor)
    return SonarFrame(image, views, spread if keep_signal else None)


def truth_views(
    snapshot: Snapshot,
    geometry: SonarGeometry,
    config: SimConfig,
    flat: np.ndarray,
    energy: np.ndarray,
    object_ids: np.ndarray,
    main_lobe: np.ndarray,
    pulsed: np.ndarray,
    spread: np.ndarray,
    floor: np.ndarray,
) -> list[SonarView]:
    """Truth boxes from each object's own echo: where it stands out of its surroundings.

    Each object's echo is rendered on its own (its hits, spread by the pulse and by the main lobe
    of the beam, without sidelobes, seabed or speckle) and compared with the noise and the clutter
    at those ranges (seabed, other echoes). The object shows where its echo beats them by 6 dB;
    its box is the connected blob around those cells out to where the echo falls to their level
    (0 dB), the outline a person draws around the echo in the displayed frame. No threshold of the
    KnOTS engine enters it (docs/simulator.md, "Labels and truth").
    """
    n_rows, n_beams = geometry.shape
    sigma_rows = config.pulse_m / 2.355 / geometry.range_step_m
    sigma_cols = main_lobe_cols(config) / 2.355
    margin_rows = int(math.ceil(3 * sigma_rows)) + 1
    margin_cols = int(math.ceil(3 * sigma_cols)) + 1
    views: list[SonarView] = []
    for obj in snapshot.objects:
        if obj.object_id >= CLUTTER_ID:
            continue
        mine = (object_ids == obj.object_id) & main_lobe
        if not mine.any():
            continue
        cells = flat[mine]
        rows, cols = cells // n_beams, cells % n_beams
        r0, r1 = max(int(rows.min()) - margin_rows, 0), min(int(rows.max()) + 1 + margin_rows, n_rows)
        c0, c1 = max(int(cols.min()) - margin_cols, 0), min(int(cols.max()) + 1 + margin_cols, n_beams)
        local = np.zeros((r1 - r0, c1 - c0), np.float32)
        np.add.at(local, (rows - r0, cols - c0), energy[mine])
        ky = 2 * int(math.ceil(3 * sigma_rows)) + 1 if sigma_rows > 0.3 else 1
        kx = 2 * int(math.ceil(3 * sigma_cols)) + 1
        echo = cv2.GaussianBlur(
            local,
            (kx, ky),
            sigmaX=max(sigma_cols, 0.3),
            sigmaY=max(sigma_rows, 0.3),
            borderType=cv2.BORDER_CONSTANT,
        )
        # Typical level around the object at its ranges: the row medians of everything plus noise.
        surround = (np.median(spread[r0:r1], axis=1) + floor[r0:r1])[:, None]
        # The object shows where its echo beats the background by 6 dB (single cells stand out of
        # the speckle); its visible extent is the whole blob around those cells, out to where its
        # echo falls to the background's own level (0 dB: the region is still twice as bright on
        # average, which the eye sees over an extended patch of speckle).
        strong = echo >= STRONG_RATIO * surround
        if strong.sum() < 3:
            continue
        visible = grown_from_seeds(strong, echo >= EDGE_RATIO * surround)
        vis_rows = np.flatnonzero(visible.any(axis=1))
        vis_cols = np.flatnonzero(visible.any(axis=0))
        if vis_cols[-1] - vis_cols[0] < 1 or vis_rows[-1] - vis_rows[0] < 1 or strong.sum() < 6:
            continue
        contrast = float((echo / surround).max())
        y0, y1 = r0 + int(vis_rows[0]), r0 + int(vis_rows[-1]) + 1
        x0, x1 = c0 + int(vis_cols[0]), c0 + int(vis_cols[-1]) + 1
        box = (float(x0), float(y0), float(x1), float(y1))
        views.append(
            SonarView(
                obj.object_id,
                box,
                int(visible.sum()),
                10 * math.log10(contrast),
                (float(geometry.range_m_at(y0)), float(geometry.range_m_at(y1))),
                (float(geometry.bearing_deg_at(x0)), float(geometry.bearing_deg_at(x1))),
            )
        )
    return views
