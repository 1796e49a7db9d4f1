"""Forward-looking-sonar image formation (see docs/simulator.md for the model and its sources).

Rays fan out over every beam and a set of elevations; the first hit of each ray returns an echo
whose strength depends on material, incidence and the vertical beam pattern. Echoes of all
elevations add up in their (range, beam) cell. Each cell then scatters with a random complex
amplitude (the coherent sum of the many scatterers in it), and the sonar's amplitude
point-spread function (the pulse along range, the beam pattern with its sidelobes across
beams) forms the image from these: speckle correlated over one resolution cell, and ringing at
the range of strong echoes. The water column itself scatters (volume reverberation, up to the
first hit of each ray), receiver noise passes through the same resolution cell, a gain per beam
(roll-off towards the edges of the sector, ripple between beams) scales echo and noise alike,
echoes nearer than the blanking range are dropped, the range samples are averaged into the
output bins and the display maps intensity to 8 bits through a gamma.

The truth boxes come from geometry alone (:func:`truth_views`): the range and bearing extent of
the surface of an object that the sonar insonifies, widened by the sonar's resolution.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
import scipy.fft

from app.core.geometry import SonarGeometry, bearing_table_deg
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
REFERENCE_RANGE_M = 3.0
# Faces count as insonified up to this incidence: beyond it a facet returns next to nothing
# (Lambert: under a fifth of its broadside echo) and only grazing rays sample it.
INCIDENCE_MAX_DEG = 80.0
# The sonar equation's detection threshold: a resolution cell shows an object when the object's own
# mean echo there is 6 dB over the mean background (noise, reverberation, other echoes) at that
# range. An object is labelled when at least one resolution cell of it does, and its box covers
# the insonified surface elements whose cells do (what a labeller can see of it).
VISIBLE_RATIO = 4.0
# The per-beam gain ripple is a property of the sonar unit: one fixed draw per survey seed.
BEAM_GAIN_STREAM = 9


@dataclass(frozen=True)
class SonarView:
    """A labelled object in one frame: its truth box (from geometry) and how strongly it shows."""

    object_id: int
    box: tuple[float, float, float, float]
    rays: int
    contrast_db: float
    range_m: tuple[float, float]
    bearing_deg: tuple[float, float]


@dataclass(frozen=True)
class SonarFrame:
    image: np.ndarray
    views: list[SonarView]
    signal: np.ndarray | None = None  # mean echo intensity (no noise, no speckle) when asked for


@dataclass(frozen=True)
class RayHits:
    """First hit of every ray in sonar terms: what it hit, where (range, bearing, elevation) and
    whether the surface there faces the sonar inside the insonified part of the vertical beam."""

    object_id: np.ndarray
    range_m: np.ndarray
    bearing_deg: np.ndarray
    elevation_deg: np.ndarray
    pattern: np.ndarray  # two-way vertical beam pattern at the ray's elevation
    insonified: np.ndarray


def noise_floor(ranges_m: np.ndarray, snr_db: float, range_max_m: float) -> np.ndarray:
    """Mean noise intensity per range: lowest in the near field, rising gently with range (as after TVG)."""

    def shape(r: np.ndarray | float) -> np.ndarray:
        return 0.6 + 0.4 * np.minimum(np.asarray(r, dtype=np.float64) / range_max_m, 1.0) ** 1.5

    return 10 ** (-snr_db / 10) * shape(ranges_m) / shape(REFERENCE_RANGE_M)


def to_display(intensity: np.ndarray, config: SimConfig) -> np.ndarray:
    """The display's 8-bit mapping: 255 (I / I_full) ** (gamma / 2), I_full = ``display_top_db``
    (dB relative to a broadside pot at 3 m); gamma 1 is linear in amplitude, smaller compresses."""
    full = 10 ** (config.display_top_db / 10)
    scaled = cv2.pow(np.maximum(intensity, 0).astype(np.float32) / full, config.display_gamma / 2)
    return np.clip(scaled * 255 + 0.5, 0, 255).astype(np.uint8)


def from_display(image: np.ndarray, config: SimConfig) -> np.ndarray:
    """Intensity from 8-bit display values (the inverse of :func:`to_display` below saturation)."""
    full = 10 ** (config.display_top_db / 10)
    return full * (np.asarray(image, dtype=np.float64) / 255) ** (2 / config.display_gamma)


def volume_weights(ray_weight: np.ndarray, end_row: np.ndarray, start_row: int, n_rows: int) -> np.ndarray:
    """Per (range, beam) cell, the vertical-beam weight of the rays that pass through water there:
    every ray from ``start_row`` up to the row of its first hit (``end_row``, ``n_rows`` if none)."""
    n_beams = ray_weight.shape[1]
    ends = np.clip(end_row, start_row, n_rows)
    flat = (ends * n_beams + np.arange(n_beams)[None, :]).ravel()
    stopped = np.bincount(flat, weights=ray_weight.ravel(), minlength=(n_rows + 1) * n_beams)
    stopped = stopped[: n_rows * n_beams].reshape(n_rows, n_beams)
    # Running sum down the rows (cv2.integral's column differences: numpy's cumsum over axis 0 is
    # several times slower here).
    summed = cv2.integral(stopped, sdepth=cv2.CV_64F)
    water = ray_weight.sum(axis=0)[None, :] - (summed[1:, 1:] - summed[1:, :-1])
    water[:start_row] = 0.0
    return np.maximum(water, 0.0).astype(np.float32)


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


def elevation_at_db(aperture_deg: float, level_db: float) -> float:
    """Elevation at which the two-way vertical main lobe has fallen by ``-level_db`` dB."""
    return aperture_deg * math.sqrt(-level_db / 10 * math.log(10) / (4 * math.log(2)))


def main_extent_deg(aperture_deg: float) -> float:
    """Elevation at which the vertical pattern reaches its floor."""
    return elevation_at_db(aperture_deg, VERTICAL_FLOOR_DB)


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


def range_resolution_m(config: SimConfig, geometry: SonarGeometry) -> float:
    """The smallest range difference the frame resolves: the pulse length combined with the range
    averaging window, or one range bin if that is coarser."""
    return max(math.hypot(config.pulse_m, config.range_average_m), geometry.range_step_m)


def average_rows(config: SimConfig, geometry: SonarGeometry) -> int:
    """Range bins averaged into each output bin (odd, 1 = none)."""
    bins = int(round(config.range_average_m / geometry.range_step_m))
    return max(1, bins | 1)


@lru_cache(maxsize=8)
def range_kernel(pulse_m: float, range_step_m: float) -> np.ndarray:
    """Amplitude response of the pulse along range (rows): Gaussian, its intensity's FWHM the pulse
    length, normalised to unit energy (sum of squares 1) so that noise keeps its variance."""
    sigma_amp = pulse_m / 2.355 / range_step_m * math.sqrt(2.0)
    if sigma_amp < 0.3:
        return np.ones(1, np.float32)
    half = int(math.ceil(3 * sigma_amp))
    x = np.arange(-half, half + 1, dtype=np.float64)
    kernel = np.exp(-0.5 * (x / sigma_amp) ** 2)
    return (kernel / np.sqrt((kernel**2).sum())).astype(np.float32)


def beam_amplitude(config: SimConfig, offsets: np.ndarray) -> np.ndarray:
    """Amplitude beam pattern across beams at column offsets: sinc main lobe (half-power width
    ``beamwidth_deg``) and sidelobes scaled so that the first one sits at ``sidelobe_db``."""
    x = 0.886 * np.asarray(offsets, dtype=np.float64) / main_lobe_cols(config)
    pattern = np.sinc(x)
    # A uniform aperture's first sidelobe is -13.3 dB; sidelobe_db rescales all of them.
    pattern[np.abs(x) > 1.0] *= 10 ** ((config.sidelobe_db + 13.26) / 20)
    return pattern


@lru_cache(maxsize=8)
def beam_kernel_fft(config: SimConfig, n_fft: int) -> np.ndarray:
    """Spectrum of the full amplitude beam pattern (main lobe and sidelobes over the whole row),
    unit energy, centred on column 0 of a circular row of ``n_fft``."""
    beams = config.n_beams
    kernel = beam_amplitude(config, np.arange(-(beams - 1), beams))
    kernel /= np.sqrt((kernel**2).sum())
    padded = np.zeros(n_fft)
    padded[:beams] = kernel[beams - 1 :]
    padded[n_fft - beams + 1 :] = kernel[: beams - 1]
    return scipy.fft.fft(padded).astype(np.complex64)


@lru_cache(maxsize=8)
def intensity_kernel_fft(config: SimConfig, n_fft: int) -> np.ndarray:
    """Spectrum of the intensity beam pattern (the square of the amplitude one), summing to 1."""
    beams = config.n_beams
    kernel = beam_amplitude(config, np.arange(-(beams - 1), beams)) ** 2
    kernel /= kernel.sum()
    padded = np.zeros(n_fft)
    padded[:beams] = kernel[beams - 1 :]
    padded[n_fft - beams + 1 :] = kernel[: beams - 1]
    return scipy.fft.rfft(padded).astype(np.complex64)


@lru_cache(maxsize=8)
def beam_gain(config: SimConfig) -> np.ndarray:
    """Receiver gain per beam (intensity factor), the same in every ping of a survey: the array
    elements' roll-off towards the edges of the sector (``edge_loss_db`` at the edge, quadratic in
    bearing) and a smooth ripple between beams (channel gains, beamformer weights) of standard
    deviation ``beam_ripple_db``, drawn once from the survey seed."""
    bearings = bearing_table_deg(config.sonar_fov_deg, config.n_beams, config.spacing)
    edge_db = -config.edge_loss_db * (bearings / (config.sonar_fov_deg / 2)) ** 2
    rng = np.random.default_rng([config.seed, BEAM_GAIN_STREAM])
    pad = 32
    white = rng.standard_normal(config.n_beams + 2 * pad)
    sigma = max(main_lobe_cols(config), 1.0)
    half = int(math.ceil(3 * sigma))
    smooth_kernel = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma) ** 2)
    ripple = np.convolve(white, smooth_kernel, mode="same")[pad:-pad]
    ripple_db = (ripple - ripple.mean()) / max(float(ripple.std()), 1e-9) * config.beam_ripple_db
    return (10 ** ((edge_db + ripple_db) / 10)).astype(np.float32)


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
    edges, width_weights, _ = elevation_grid(config)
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
    valid = np.isfinite(range_m) & (range_m >= config.blanking_m) & (range_m <= geometry.range_max_m)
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
        (
            np.bincount(flat0, weights=e * (1 - f), minlength=cells)
            + np.bincount(flat1, weights=e * f, minlength=cells)
        )
        .reshape(n_rows, n_beams)
        .astype(np.float32)
    )

    # Volume reverberation: the water each ray crosses before its first hit scatters weakly and
    # uniformly; after the TVG it is level with range but for the residual trend and absorption.
    if config.volume_db > -120:
        start = int(math.ceil((config.blanking_m - geometry.range_min_m) / geometry.range_step_m))
        start = min(max(start, 0), n_rows)
        reach_m = np.where(np.isfinite(range_m), range_m, np.inf)
        hit_row = (reach_m - geometry.range_min_m) / geometry.range_step_m
        end = np.ceil(np.minimum(hit_row, n_rows)).astype(np.int64)
        water = volume_weights(weight, end, start, n_rows)
        centres = 0.5 * (edges[:-1] + edges[1:])
        full = float((vertical_pattern(centres, config.vertical_aperture_deg) * width_weights).sum())
        ranges = geometry.ranges_m()
        trend = ranges / REFERENCE_RANGE_M * 10 ** (-2 * ABSORPTION_DB_PER_M * ranges / 10)
        level = 10 ** (config.volume_db / 10) / full
        signal += (water * (level * trend)[:, None]).astype(np.float32)

    floor = noise_floor(geometry.ranges_m(), snr_db, geometry.range_max_m).astype(np.float32)
    intensity = form_intensity(signal, floor, geometry, config, rng)
    image = to_display(intensity, config)

    insonified = valid & (cos_inc > math.cos(math.radians(INCIDENCE_MAX_DEG)))
    insonified &= np.abs(elevation) <= main_extent_deg(config.vertical_aperture_deg)
    pattern = vertical_pattern(elevation, config.vertical_aperture_deg)
    rays = RayHits(hits.object_id, range_m, bearing, elevation, pattern, insonified)
    object_deposits = (flat0, e, hits.object_id[deposit])
    views = truth_views(snapshot, geometry, config, rays, object_deposits, signal, floor)
    mean = mean_echo(signal, geometry, config) * beam_gain(config)[None, :] if keep_signal else None
    return SonarFrame(image, views, mean)


def _filter_rows(field: np.ndarray, kernel: np.ndarray, border: int) -> np.ndarray:
    """Convolve every column of a real array with ``kernel`` along the rows (range)."""
    if kernel.size == 1:
        return field * kernel[0]
    return cv2.sepFilter2D(field, -1, np.ones(1, np.float32), kernel, borderType=border)


def form_intensity(
    signal: np.ndarray,
    floor: np.ndarray,
    geometry: SonarGeometry,
    config: SimConfig,
    rng: np.random.Generator,
) -> np.ndarray:
    """Image intensity from the echo energy per cell: coherent, speckled, with receiver noise.

    Every cell scatters with amplitude sqrt(E + N) times a unit complex Gaussian, E its echo
    energy and N the noise floor of its range (receiver noise is white before beamforming and
    pulse compression, so it passes through the same response). The pulse (along range) and the
    full beam pattern (across beams, sidelobes included) convolve these amplitudes, both with unit
    energy, so the mean intensity is the echo spread by the point-spread function plus the floor,
    the intensity is exponentially distributed about it (Rayleigh amplitude) and neighbouring
    pixels are correlated over one resolution cell. ``speckle_looks`` independent fields are
    averaged (1 = fully developed speckle). The per-beam receiver gain scales the result.
    """
    n_rows, n_beams = signal.shape
    pulse = range_kernel(config.pulse_m, geometry.range_step_m)
    n_fft = int(2 ** math.ceil(math.log2(2 * n_beams)))
    kernel = beam_kernel_fft(config, n_fft)[None, :]
    amplitude = np.sqrt(signal + floor[:, None]).astype(np.float32)
    total = np.zeros((n_rows, n_beams), np.float32)
    field = np.empty((n_rows, n_beams), np.complex64)
    for _ in range(config.speckle_looks):
        white = rng.standard_normal((2, n_rows, n_beams), dtype=np.float32)
        field.real = _filter_rows(amplitude * white[0], pulse, cv2.BORDER_REFLECT)
        field.imag = _filter_rows(amplitude * white[1], pulse, cv2.BORDER_REFLECT)
        spectrum = scipy.fft.fft(field, n=n_fft, axis=1)
        spectrum *= kernel
        image = scipy.fft.ifft(spectrum, axis=1, overwrite_x=True)[:, :n_beams]
        total += image.real**2 + image.imag**2
    # The envelope is sampled finer than the output bins and the samples' intensities averaged
    # over the averaging window: incoherent, so speckle smooths and its grain lengthens in range.
    window = average_rows(config, geometry)
    if window > 1:
        total = cv2.blur(total, (1, window), borderType=cv2.BORDER_REFLECT)
    # Each white component has variance 1; a unit complex Gaussian has E|z|^2 = 1, hence the 1/2.
    return total * (beam_gain(config)[None, :] / (2 * config.speckle_looks))


def mean_echo(signal: np.ndarray, geometry: SonarGeometry, config: SimConfig) -> np.ndarray:
    """Mean intensity of the echoes alone (no noise, no speckle): the energy per cell spread by the
    pulse and the beam pattern's intensity."""
    n_beams = signal.shape[1]
    pulse = range_kernel(config.pulse_m, geometry.range_step_m) ** 2
    pulsed = _filter_rows(signal, pulse, cv2.BORDER_CONSTANT)
    window = average_rows(config, geometry)
    if window > 1:
        pulsed = cv2.blur(pulsed, (1, window), borderType=cv2.BORDER_CONSTANT)
    busy = np.flatnonzero(pulsed.max(axis=1) > 0)
    spread = np.zeros_like(pulsed)
    if busy.size:
        n_fft = int(2 ** math.ceil(math.log2(2 * n_beams)))
        spectrum = scipy.fft.rfft(pulsed[busy], n=n_fft, axis=1)
        spectrum *= intensity_kernel_fft(config, n_fft)[None, :]
        spread[busy] = np.maximum(scipy.fft.irfft(spectrum, n=n_fft, axis=1)[:, :n_beams], 0.0)
    return spread


def _widened_bearings(config: SimConfig, lo_deg: float, hi_deg: float) -> tuple[float, float]:
    """A bearing interval widened by half a beam width on each side (in sin(bearing) for
    sine-spaced beams, whose width grows off axis; in degrees for uniform ones)."""
    if config.spacing == "sine":
        half = math.sin(math.radians(config.beamwidth_deg)) / 2
        lo = math.degrees(math.asin(max(math.sin(math.radians(lo_deg)) - half, -1.0)))
        hi = math.degrees(math.asin(min(math.sin(math.radians(hi_deg)) + half, 1.0)))
        return lo, hi
    return lo_deg - config.beamwidth_deg / 2, hi_deg + config.beamwidth_deg / 2


def truth_views(
    snapshot: Snapshot,
    geometry: SonarGeometry,
    config: SimConfig,
    rays: RayHits,
    deposits: tuple[np.ndarray, np.ndarray, np.ndarray],
    signal: np.ndarray,
    floor: np.ndarray,
) -> list[SonarView]:
    """Truth boxes from geometry: per object, the range and bearing extent of its insonified surface.

    The insonified surface is the set of first hits of the object (so nothing hidden behind another
    object counts) on faces turned towards the sonar (incidence under 80 deg), between the
    blanking range and the maximum range, inside the vertical beam. What shows of it is decided
    by the sonar equation per resolution cell: the object's mean echo alone (its deposits spread
    by the pulse and the main lobe, without speckle) against the mean of everything else at that
    range (row median of the echoes and reverberation, plus the noise floor). An object is
    labelled when at least one resolution cell of it is 6 dB over; its box is the range and bearing
    extent of the surface elements whose cells are, widened by the sonar's own resolution: half a
    beam width on each side in bearing, half the range resolution on each side in range. No image
    processing enters either (docs/simulator.md).
    """
    n_rows, n_beams = geometry.shape
    flat, energy, object_ids = deposits
    resolution_m = range_resolution_m(config, geometry)
    lobe_cols = main_lobe_cols(config)
    sigma_rows = resolution_m / 2.355 / geometry.range_step_m
    sigma_cols = lobe_cols / 2.355
    cell_area = max(1, int(round(lobe_cols * resolution_m / geometry.range_step_m)))
    margin_rows = int(math.ceil(3 * sigma_rows)) + 1
    margin_cols = int(math.ceil(3 * sigma_cols)) + 1
    pulse_power = range_kernel(config.pulse_m, geometry.range_step_m) ** 2
    pulsed = _filter_rows(signal, pulse_power, cv2.BORDER_CONSTANT)
    views: list[SonarView] = []
    for obj in snapshot.objects:
        if obj.object_id >= CLUTTER_ID:
            continue
        lit = rays.insonified & (rays.object_id == obj.object_id)
        mine = object_ids == obj.object_id
        if not lit.any() or not mine.any():
            continue
        # Visibility: the object's own mean echo against the mean background at its ranges.
        cells = flat[mine]
        rows, cols = cells // n_beams, cells % n_beams
        r0, r1 = max(int(rows.min()) - margin_rows, 0), min(int(rows.max()) + 1 + margin_rows, n_rows)
        c0, c1 = max(int(cols.min()) - margin_cols, 0), min(int(cols.max()) + 1 + margin_cols, n_beams)
        local = np.zeros((r1 - r0, c1 - c0), np.float32)
        np.add.at(local, (rows - r0, cols - c0), energy[mine])
        echo = cv2.GaussianBlur(
            local,
            (2 * margin_cols - 1, 2 * margin_rows - 1),
            sigmaX=max(sigma_cols, 0.3),
            sigmaY=max(sigma_rows, 0.3),
            borderType=cv2.BORDER_CONSTANT,
        )
        surround = (np.median(pulsed[r0:r1], axis=1) + floor[r0:r1])[:, None]
        ratio = echo / surround
        if int((ratio >= VISIBLE_RATIO).sum()) < cell_area:
            continue
        # Extent: the insonified surface elements whose resolution cell shows the object (its mean
        # echo there over the threshold), widened by the resolution.
        lit_rows = np.floor((rays.range_m[lit] - geometry.range_min_m) / geometry.range_step_m)
        lit_rows = np.clip(lit_rows.astype(np.int64) - r0, 0, r1 - r0 - 1)
        lit_cols = np.clip(np.nonzero(lit)[1] - c0, 0, c1 - c0 - 1)
        seen = ratio[lit_rows, lit_cols] >= VISIBLE_RATIO
        if not seen.any():
            continue
        ranges = rays.range_m[lit][seen]
        bearings = rays.bearing_deg[lit][seen]
        b_lo, b_hi = _widened_bearings(config, float(bearings.min()), float(bearings.max()))
        near_m = max(float(ranges.min()) - resolution_m / 2, geometry.range_min_m)
        far_m = min(float(ranges.max()) + resolution_m / 2, geometry.range_max_m)
        x0 = float(np.clip(geometry.x_at_bearing(b_lo), 0, n_beams))
        x1 = float(np.clip(geometry.x_at_bearing(b_hi), 0, n_beams))
        y0 = float(np.clip(geometry.y_at_range(near_m), 0, n_rows))
        y1 = float(np.clip(geometry.y_at_range(far_m), 0, n_rows))
        if x1 - x0 < 0.5 or y1 - y0 < 0.5:
            continue
        views.append(
            SonarView(
                obj.object_id,
                (round(x0, 2), round(y0, 2), round(x1, 2), round(y1, 2)),
                int(seen.sum()),
                10 * math.log10(float(ratio.max())),
                (near_m, far_m),
                (b_lo, b_hi),
            )
        )
    return views
