"""Range finders: one band of sonar columns -> echo candidates, best first (paper III.C).

``clusters`` (the paper): runs of rows where the closed image holds occupancy in the band, longer
than ``min_run``, not spilling outside it; the nearest wins; its connected component is the box.

``band`` (the default): a matched contrast profile. Per row, the bright end of the band (its
``band_percentile``) is compared with the same percentile of the band's flanks, the columns just
beside it. An object's echo is bright over the band's bearings and not beside them, while what
spans the band and its flanks alike (the seabed or a tank floor, a wall, sidelobe arcs, near-field
clutter, a noise floor rising with range) cancels. The profile, in units of its own robust spread,
holds the candidates: runs above ``edge_sigma`` that reach ``seed_sigma``, joined over
``join_gap_m``. An object that returns less than the lit floor it lies on is a dark shape instead:
the same runs in the band's median profile turned over, kept when their summed darkness reaches
``dark_detect_sigma``. Each bright run scores its contrast mass (sum of the profile over its
rows), weighted by the range prior when the survey gives the class's size, plus the acoustic
shadow behind it (the band darker than its flanks), times its peak, times ``window_edge_factor``
for a run at either end of the range window (near-field clutter, or an echo the window cuts); the
box spans the band and the run's rows within ``echo_peak_fraction`` of its peak.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from app.core.geometry import SonarGeometry
from app.core.params import TransferParams
from app.core.preprocess import Stages, _beam_step_deg, _segments, odd_size
from app.core.transfer.band import Request
from app.core.transfer.results import Candidate, Search

# Candidates beyond this rank are never kept (see assign.py), so their confidence is not computed.
MAX_RANKED = 4
_NO_ECHO = "no echo in the azimuth band stands out from its flanks"
_TOO_NEAR = "every candidate is much nearer than the optical box size implies for its class"


class ComponentFinder:
    """Connected components of the closed frame, labelled once, on first need."""

    def __init__(self, closed: np.ndarray) -> None:
        self.closed = closed
        self.labels: np.ndarray | None = None
        self.stats: np.ndarray | None = None

    def get(self) -> tuple[np.ndarray, np.ndarray]:
        if self.labels is None or self.stats is None:
            _, labels, stats, _ = cv2.connectedComponentsWithStats(
                self.closed, connectivity=8, ltype=cv2.CV_32S
            )
            self.labels, self.stats = labels, stats
        return self.labels, self.stats


def search(
    stages: Stages,
    geometry: SonarGeometry,
    request: Request,
    params: TransferParams,
    finder: ComponentFinder,
) -> Search:
    """Candidates for one band with the preset's range method, or the reason there are none."""
    n_cols = stages.closed.shape[1]
    c0, c1 = request.band
    col0 = int(math.floor(max(c0, 0.0)))
    col1 = int(math.ceil(min(c1, float(n_cols))))
    if c1 <= 0 or c0 >= n_cols or col1 <= col0:
        return Search.miss("outside the sonar field of view")
    if stages.note and not np.any(stages.binarised):
        return Search.miss(stages.note)
    if params.range_method == "band":
        return _band_profile(stages, geometry, request, params, col0, col1)
    return _clusters(stages, geometry, request, params, finder, col0, col1)


def prior_weights(
    runs: list[tuple[int, int]], geometry: SonarGeometry, request: Request, params: TransferParams
) -> list[float | None]:
    """Per run, the log-normal range prior about the expected range (1 without a prior); None for
    runs nearer than ``prior_tolerance`` x the expected range."""
    if params.cluster_choice == "nearest" or request.expected_range_m is None:
        return [1.0] * len(runs)
    expected = request.expected_range_m
    out: list[float | None] = []
    for a, b in runs:
        centre = float(geometry.range_m_at((a + b) / 2))
        if centre < params.prior_tolerance * expected:
            out.append(None)
            continue
        log_ratio = math.log(max(centre, 1e-3) / expected)
        out.append(math.exp(-0.5 * (log_ratio / params.prior_sigma) ** 2))
    return out


# At most this many columns of a band (or of its flanks) enter a row's quantile: evenly spread,
# they estimate it as well as all of them, and a wide band costs no more than a narrow one.
_QUANTILE_COLUMNS = 24


def band_levels(
    stages: Stages, params: TransferParams, col0: int, col1: int, fractions: tuple[float, ...]
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per quantile in ``fractions``: per row, the band's quantile and its flanks' (the
    ``flank_fraction`` x band width of columns each side), grey levels of the smoothed frame."""
    smoothed = stages.smoothed if stages.smoothed is not None else stages.raw
    n_cols = smoothed.shape[1]
    flank = max(2, int(round(params.flank_fraction * (col1 - col0))))
    flank_cols = [*range(max(0, col0 - flank), col0), *range(col1, min(n_cols, col1 + flank))]
    if not flank_cols:
        flank_cols = list(range(n_cols))
    inside = _row_quantiles(smoothed, list(range(col0, col1)), fractions)
    outside = _row_quantiles(smoothed, flank_cols, fractions)
    return inside, outside


def band_profiles(
    stages: Stages,
    geometry: SonarGeometry,
    params: TransferParams,
    col0: int,
    col1: int,
    fractions: tuple[float, ...],
) -> list[np.ndarray]:
    """Per quantile in ``fractions``: per row, the band's quantile minus its flanks', smoothed over
    ``profile_smooth_m``, in units of that profile's robust spread over the frame's rows."""
    inside, outside = band_levels(stages, params, col0, col1, fractions)
    rows = odd_size(params.profile_smooth_m / geometry.range_step_m)
    return [_normalised(i - o, rows) for i, o in zip(inside, outside, strict=True)]


def flank_contrast(
    inside: np.ndarray, outside: np.ndarray, rows: tuple[int, int], *, darker: bool = False
) -> float:
    """How much brighter the band is than its flanks over ``rows`` (mean of the rows' levels), as a
    share of the flanks' level: 0 for seabed lit alike across the band, ~1 for an echo twice as
    bright. With ``darker``, how much darker (1: black on a lit floor)."""
    band = float(inside[rows[0] : rows[1]].mean())
    flanks = float(outside[rows[0] : rows[1]].mean())
    return max(0.0, flanks - band if darker else band - flanks) / max(flanks, 1.0)


def _normalised(diff_row: np.ndarray, rows: int) -> np.ndarray:
    """A profile smoothed over ``rows`` in units of its robust spread (MAD) over the frame's rows."""
    column = diff_row.reshape(-1, 1)
    if rows > 1:
        column = cv2.blur(column, (1, rows), borderType=cv2.BORDER_REFLECT_101)
    diff = column.ravel()
    spread = 1.4826 * float(np.median(np.abs(diff - np.median(diff))))
    return np.asarray(diff / max(spread, 1e-3), dtype=np.float32)


def band_profile(
    stages: Stages, geometry: SonarGeometry, params: TransferParams, col0: int, col1: int
) -> np.ndarray:
    """The band's contrast profile at ``band_percentile`` (see :func:`band_profiles`)."""
    return band_profiles(stages, geometry, params, col0, col1, (params.band_percentile / 100.0,))[0]


def _row_quantiles(image: np.ndarray, cols: list[int], fractions: tuple[float, ...]) -> list[np.ndarray]:
    step = max(1, -(-len(cols) // _QUANTILE_COLUMNS))
    block = image[:, cols[::step]]
    kth = [int(round(f * (block.shape[1] - 1))) for f in fractions]
    part = np.partition(block, sorted(set(kth)), axis=1)
    return [part[:, k].astype(np.float32) for k in kth]


def _band_profile(
    stages: Stages, geometry: SonarGeometry, request: Request, params: TransferParams, col0: int, col1: int
) -> Search:
    fractions = (params.band_percentile / 100.0, 0.5)
    inside, outside = band_levels(stages, params, col0, col1, fractions)
    smooth_rows = odd_size(params.profile_smooth_m / geometry.range_step_m)
    profile, median_profile = (_normalised(i - o, smooth_rows) for i, o in zip(inside, outside, strict=True))
    range_step = geometry.range_step_m
    # How much darker the band is than its flanks: the shadow behind an echo, or a dark shape.
    dark = np.maximum(-median_profile, 0.0)
    runs = _runs(profile, params, range_step)
    dark_runs = _runs(dark, params, range_step) if params.dark_detect_sigma > 0 else []
    if not runs and not dark_runs:
        return Search.miss(_NO_ECHO)
    weights = prior_weights(runs, geometry, request, params)
    shadow_rows = int(round(params.shadow_m / range_step))
    edge_rows = int(round(params.window_edge_m / range_step))
    # Rows over which the profile's noise is correlated: the frame's smoothing plus the profile's.
    cell_rows = smooth_rows + odd_size(params.band_smooth_m / range_step) - 1
    band_rad = math.radians(abs(float(geometry.bearing_deg_at(col1)) - float(geometry.bearing_deg_at(col0))))

    def edge_factor(a: int, b: int) -> float:  # near-field clutter, or an echo cut by the window
        return params.window_edge_factor if a < edge_rows or b > len(profile) - edge_rows else 1.0

    found = []
    for (a, b), weight in zip(runs, weights, strict=True):
        if weight is None:
            continue
        echo_mass = float(np.maximum(profile[a:b], 0.0).sum())
        # The score adds the shadow; the detection test reads the echo alone.
        mass = echo_mass + params.shadow_weight * float(dark[b : b + shadow_rows].sum())
        peak, y0, echo_end = _peak_rows(profile, a, b, params.echo_peak_fraction)
        y1 = echo_end
        if params.min_depth_widths > 0:
            y1 = far_edge(profile, echo_end, y0 + depth_rows(geometry, y0, band_rad, params), params)
        # How much stands out, times how clearly: energy times peak contrast.
        score = mass * peak * weight * edge_factor(a, b)
        # The detection test: the echo's contrast summed over its rows, against the spread such a
        # sum has over noise alone (the profile's unit sigma, correlated over cell_rows rows).
        echo_sigma = echo_mass / math.sqrt((b - a) * cell_rows)
        found.append(Candidate(score, (col0, y0, col1, y1), 0.0, echo_sigma, (y0, echo_end)))
    front_rows = int(round(params.dark_front_m / range_step))
    for (a, b), weight in zip(dark_runs, prior_weights(dark_runs, geometry, request, params), strict=True):
        if weight is None:
            continue
        # A dark shape on a lit floor: found like an echo, on the median profile turned over.
        mass = float(dark[a:b].sum())
        echo_sigma = mass / math.sqrt((b - a) * cell_rows)
        if echo_sigma < params.dark_detect_sigma:
            continue  # shadows and darker patches of floor are common: only a clear shape counts
        peak, y0, y1 = _peak_rows(dark, a, b, params.echo_peak_fraction)
        # A bright run the shape starts inside or just behind is the object's lit front: the box
        # starts there.
        box_y0 = min((ra for ra, rb in runs if ra <= y0 and y0 - rb <= front_rows), default=y0)
        score = params.dark_weight * mass * peak * weight * edge_factor(a, b)
        found.append(Candidate(score, (col0, box_y0, col1, y1), 0.0, echo_sigma, (y0, y1), dark=True))
    if not found:
        return Search.miss(_TOO_NEAR if runs else _NO_ECHO)
    strongest = max(c.echo_sigma for c in found)
    found = [c for c in found if c.echo_sigma >= params.detect_sigma]
    if not found:
        return Search.miss(
            f"no echo in the azimuth band is strong enough to be an object: the strongest stands "
            f"{strongest:.1f} sigma above its flanks, detect_sigma is {params.detect_sigma:g}"
        )
    found.sort(key=lambda c: -c.score)
    for candidate in found[:MAX_RANKED]:  # the only ones the choice can keep
        # Clearly an echo when the band is much brighter than its flanks (half again: 0.63).
        rows = candidate.echo_rows or (candidate.box[1], candidate.box[3])
        # (A dark shape: how much darker the band's median is than its flanks'.)
        level = 1 if candidate.dark else 0
        ratio = flank_contrast(inside[level], outside[level], rows, darker=candidate.dark)
        candidate.contrast = 1.0 - math.exp(-ratio / 0.5)
        # ... and sure when it is strong: a noise blip just past detect_sigma stays doubtful.
        candidate.contrast *= 1.0 - math.exp(-candidate.echo_sigma / params.sure_sigma)
    return Search(found)


def _clusters(
    stages: Stages,
    geometry: SonarGeometry,
    request: Request,
    params: TransferParams,
    finder: ComponentFinder,
    col0: int,
    col1: int,
) -> Search:
    closed = stages.closed
    n_cols = closed.shape[1]
    band = closed[:, col0:col1]
    nonzero_rows = band.max(axis=1) > 0
    if not nonzero_rows.any():
        return Search.miss("no occupied pixels in the azimuth band")
    range_step = geometry.range_step_m
    min_run = params.min_run(range_step)
    runs = [(a, b) for a, b in _segments(nonzero_rows) if b - a > min_run]
    if not runs:
        return Search.miss(f"no range cluster longer than {min_run} rows in the azimuth band")
    outside = params.outside(_beam_step_deg(geometry))
    kept: list[tuple[int, int]] = []
    for start, end in runs:
        spill = np.zeros(end - start, dtype=bool)
        left_lo = col0 - outside - 1
        if left_lo >= 0:
            spill |= np.all(closed[start:end, left_lo:col0] == 255, axis=1)
        right_hi = col1 + outside + 1
        if right_hi <= n_cols:
            spill |= np.all(closed[start:end, col1:right_hi] == 255, axis=1)
        if np.count_nonzero(spill) <= params.outside_row_fraction * (end - start) and not (
            params.outside_row_fraction == 0 and spill.any()
        ):
            kept.append((start, end))
    if not kept:
        return Search.miss(
            f"every range cluster extends more than {outside} columns outside the azimuth band"
        )
    weights = prior_weights(kept, geometry, request, params)
    labels, stats = finder.get()
    found = []
    for index, ((start, end), weight) in enumerate(zip(kept, weights, strict=True)):
        if weight is None:
            continue
        occupancy = float(np.count_nonzero(band[start:end])) / max(1, band[start:end].size)
        # The paper takes the nearest cluster; with a prior, its evidence (occupied cells) counts.
        score = (
            weight * float(np.count_nonzero(band[start:end]))
            if params.cluster_choice != "nearest"
            else float(len(kept) - index)
        )
        counts = np.bincount(labels[start:end, col0:col1].ravel(), minlength=stats.shape[0])
        counts[0] = 0
        component = int(np.argmax(counts))
        x, y, w, h = (int(v) for v in stats[component, :4])
        found.append(Candidate(score, (x, y, x + w, y + h), occupancy))
    if not found:
        return Search.miss(_TOO_NEAR)
    found.sort(key=lambda c: -c.score)
    return Search(found)


def far_edge(profile: np.ndarray, echo_end: int, reach: int, params: TransferParams) -> int:
    """The box's far edge: past the echo's rows, on while the band is not darker than its flanks by
    ``depth_stop_sigma`` (the object's weak far side; its shadow stops it), up to ``reach``."""
    reach = min(len(profile), reach)
    if reach <= echo_end:
        return echo_end
    stops = np.flatnonzero(profile[echo_end:reach] <= -params.depth_stop_sigma)
    return echo_end + int(stops[0]) if len(stops) else reach


def depth_rows(geometry: SonarGeometry, row: int, band_rad: float, params: TransferParams) -> int:
    """Rows of ``min_depth_widths`` x the band's cross-range width (``band_rad`` of arc) at ``row``."""
    width_m = float(geometry.range_m_at(row)) * band_rad
    return int(round(params.min_depth_widths * width_m / geometry.range_step_m))


def _peak_rows(values: np.ndarray, a: int, b: int, fraction: float) -> tuple[float, int, int]:
    """A run's peak and its own rows, where ``values`` stay within ``fraction`` of that peak."""
    peak = float(values[a:b].max())
    strong = np.flatnonzero(values[a:b] >= fraction * peak)
    return peak, a + int(strong[0]), a + int(strong[-1]) + 1


def _runs(profile: np.ndarray, params: TransferParams, range_step_m: float) -> list[tuple[int, int]]:
    """Runs of rows above ``edge_sigma`` that reach ``seed_sigma``, joined over ``join_gap_m``, at
    least ``min_echo_m`` long."""
    runs = _merge(_segments(profile > params.edge_sigma), int(round(params.join_gap_m / range_step_m)))
    min_rows = max(1, int(round(params.min_echo_m / range_step_m)))
    return [(a, b) for a, b in runs if b - a >= min_rows and float(profile[a:b].max()) >= params.seed_sigma]


def _merge(segments: list[tuple[int, int]], gap_rows: int) -> list[tuple[int, int]]:
    """Join runs separated by at most ``gap_rows`` rows (one object's returns often break up)."""
    merged: list[tuple[int, int]] = []
    for start, end in segments:
        if merged and start - merged[-1][1] <= gap_rows:
            merged[-1] = (merged[-1][0], end)
        else:
            merged.append((start, end))
    return merged
