"""Sonar preprocessing of paper III.B: brighten, diffuse, dering + binarise, close.

Every stage is kept as a uint8 image of the frame's shape so it can be shown to a reviewer.
Our reading of the paper's text, and the exact formulas, are in docs/engine.md.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np

from app.core.errors import InputError
from app.core.geometry import SonarGeometry
from app.core.params import TransferParams

STAGES = ("raw", "brightened", "diffused", "binarised", "closed")


@dataclass
class Stages:
    """The image after each preprocessing stage (uint8, all the frame's shape)."""

    raw: np.ndarray
    brightened: np.ndarray
    diffused: np.ndarray
    binarised: np.ndarray
    closed: np.ndarray
    background_mean: float = 0.0
    background_std: float = 0.0
    row_threshold: float = 0.0
    occupied_rows: np.ndarray | None = None  # bool per row: passed the row test
    note: str | None = None  # why nothing can be occupied (empty or constant frame), if so
    smoothed: np.ndarray | None = (
        None  # float32 raw frame averaged over a resolution cell (range_method="band")
    )

    def get(self, name: str) -> np.ndarray:
        if name not in STAGES:
            raise InputError(f"unknown stage {name!r}; use one of {', '.join(STAGES)}", field="stage")
        image: np.ndarray = getattr(self, name)
        return image


def check_sonar_image(image: np.ndarray, geometry: SonarGeometry, *, name: str = "sonar image") -> np.ndarray:
    """Return the image if it is 8-bit greyscale of the geometry's shape, else raise a clear InputError."""
    if not isinstance(image, np.ndarray):
        raise InputError(f"{name}: not an image array")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim != 2:
        raise InputError(
            f"{name}: has {image.shape[2] if image.ndim == 3 else image.ndim} channels; a polar sonar "
            "frame must be 8-bit greyscale (save it as a single-channel PNG)",
            file=name,
        )
    if image.dtype != np.uint8:
        raise InputError(
            f"{name}: pixels are {image.dtype}, not 8-bit; convert the frame to 8-bit greyscale "
            "(e.g. scale 16-bit values by 1/257)",
            file=name,
        )
    if image.shape != geometry.shape:
        raise InputError(
            f"{name}: image is {image.shape[1]}x{image.shape[0]} (beams x ranges), but sonar.json "
            f"declares {geometry.n_beams} beams and the frame should have {geometry.n_ranges} rows",
            file=name,
        )
    return np.ascontiguousarray(image)


def brighten(image: np.ndarray, params: TransferParams) -> np.ndarray:
    """Brightness then contrast, each raised by its gain (paper: +50%).

    brightness: ``b = clip(x * (1 + brightness_gain))``; contrast about the mean grey ``m`` of the
    brightened frame: ``y = clip(m + (1 + contrast_gain) * (b - m))``. Both in one lookup table.
    """
    levels = np.arange(256, dtype=np.float64)
    bright = np.clip(np.rint(levels * (1.0 + params.brightness_gain)), 0, 255)
    hist = cv2.calcHist([image], [0], None, [256], [0, 256]).ravel().astype(np.float64)
    mean = float(hist @ bright / max(hist.sum(), 1.0))
    table = np.clip(np.rint(mean + (1.0 + params.contrast_gain) * (bright - mean)), 0, 255).astype(np.uint8)
    return cv2.LUT(image, table)


def _conduct_flux(diff: np.ndarray, out: np.ndarray, params: TransferParams) -> None:
    """out = step * c(|diff|) * diff with the Perona-Malik conduction function."""
    kappa2 = params.diffusion_kappa * params.diffusion_kappa
    if params.diffusion_conduction == "exp":
        cv2.multiply(diff, diff, dst=out, scale=-1.0 / kappa2)
        cv2.exp(out, dst=out)
        cv2.multiply(out, diff, dst=out, scale=params.diffusion_step)
    else:
        cv2.multiply(diff, diff, dst=out, scale=1.0 / kappa2)
        cv2.add(out, 1.0, dst=out)
        cv2.divide(diff, out, dst=out, scale=params.diffusion_step)


def diffuse_fast(image: np.ndarray, params: TransferParams, iterations: int | None = None) -> np.ndarray:
    """Perona-Malik diffusion, 4 neighbours, zero flux at the border; float32, fused OpenCV ops.

    Each pair of neighbours shares one flux, computed once and added to one pixel and taken from
    the other, so an iteration costs two differences and two conductions instead of four.
    """
    u = image.astype(np.float32)
    n_iter = params.diffusion_iterations if iterations is None else iterations
    rows, cols = u.shape
    if n_iter == 0 or rows < 2 or cols < 2:
        return u
    diff_e = np.empty((rows, cols - 1), np.float32)
    diff_s = np.empty((rows - 1, cols), np.float32)
    flux_e = np.empty_like(diff_e)
    flux_s = np.empty_like(diff_s)
    for _ in range(n_iter):
        cv2.subtract(u[:, 1:], u[:, :-1], dst=diff_e)
        cv2.subtract(u[1:, :], u[:-1, :], dst=diff_s)
        _conduct_flux(diff_e, flux_e, params)
        _conduct_flux(diff_s, flux_s, params)
        for view, flux, sign in (
            (u[:, :-1], flux_e, 1),
            (u[:, 1:], flux_e, -1),
            (u[:-1, :], flux_s, 1),
            (u[1:, :], flux_s, -1),
        ):
            if sign > 0:
                cv2.add(view, flux, dst=view)
            else:
                cv2.subtract(view, flux, dst=view)
    return u


def diffuse_reference(image: np.ndarray, params: TransferParams) -> np.ndarray:
    """Plain NumPy Perona-Malik (Kovesi/medpy form), the reference the fast path must match."""
    u = image.astype(np.float32)
    kappa = np.float32(params.diffusion_kappa)
    step = np.float32(params.diffusion_step)
    for _ in range(params.diffusion_iterations):
        grad_n = np.zeros_like(u)
        grad_s = np.zeros_like(u)
        grad_e = np.zeros_like(u)
        grad_w = np.zeros_like(u)
        grad_n[1:, :] = u[:-1, :] - u[1:, :]
        grad_s[:-1, :] = u[1:, :] - u[:-1, :]
        grad_e[:, :-1] = u[:, 1:] - u[:, :-1]
        grad_w[:, 1:] = u[:, :-1] - u[:, 1:]
        total = np.zeros_like(u)
        for grad in (grad_n, grad_s, grad_e, grad_w):
            if params.diffusion_conduction == "exp":
                conduction = np.exp(-((grad / kappa) ** 2))
            else:
                conduction = 1.0 / (1.0 + (grad / kappa) ** 2)
            total += conduction * grad
        u += step * total
    return u


def background_rows(geometry: SonarGeometry, params: TransferParams) -> int:
    """Rows assumed empty: those nearer than ``background_range_m``.

    When the window starts beyond that range (e.g. an ARIS starting at 3 m), take the first rows
    spanning ``background_range_m`` of range instead, at least 2.
    """
    ranges = geometry.ranges_m()
    count = int(np.count_nonzero(ranges < params.background_range_m))
    if count < 2:
        count = int(np.count_nonzero(ranges < geometry.range_min_m + params.background_range_m))
    return max(2, min(count, geometry.n_ranges))


def _segments(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) of each run of True in a 1-D mask."""
    padded = np.concatenate([[False], mask, [False]])
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def robust_row_stats(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row: median and a robust standard deviation (interquartile range / 1.349).

    Taken over about 64 evenly spread columns, plenty for a robust estimate and cheap.
    """
    sample = image[:, :: max(1, image.shape[1] // 64)]
    n = sample.shape[1]
    kth = [n // 4, n // 2, (3 * n) // 4]
    part = np.partition(sample, kth, axis=1)
    q1, q2, q3 = (part[:, k].astype(np.float32) for k in kth)
    return q2, (q3 - q1) / 1.349


def _row_stats(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mean = image.mean(axis=1, dtype=np.float64)
    var = np.maximum((image.astype(np.float64) ** 2).mean(axis=1) - mean**2, 0.0)
    return mean, np.sqrt(var)


def preprocess(
    image: np.ndarray,
    geometry: SonarGeometry,
    params: TransferParams,
    *,
    full_diffusion: bool = False,
    timings: dict[str, float] | None = None,
) -> Stages:
    """Run every stage of paper III.B on a polar frame.

    With ``diffusion_method="fast"`` only the rows that can pass the row test are diffused: the
    explicit scheme (step <= 1/4) is a convex average, so after N iterations a pixel never exceeds
    the maximum of its input within N rows; rows whose neighbourhood stays below the row threshold
    stay unoccupied whatever the diffusion does. Their ``diffused`` stage then shows the brightened
    value; pass ``full_diffusion=True`` for display, which changes no binarised pixel.
    ``timings``, when given, receives the milliseconds spent in each stage.
    """
    clock = _Clock(timings)
    raw = check_sonar_image(image, geometry)
    brightened = brighten(raw, params)
    clock.lap("brighten")
    if params.range_method == "band":
        return _preprocess_band(raw, brightened, geometry, params, clock)
    n_iter = params.diffusion_iterations
    n_rows = raw.shape[0]
    bg_rows = background_rows(geometry, params)

    if params.diffusion_method == "reference":
        diffused_f = diffuse_reference(brightened, params)
    elif full_diffusion or n_iter == 0:
        diffused_f = diffuse_fast(brightened, params)
    else:
        diffused_f = brightened.astype(np.float32)
        # Background band first (exact below bg_rows: the artificial edge is n_iter rows away).
        band_end = min(n_rows, bg_rows + n_iter + 1)
        diffused_f[:bg_rows] = diffuse_fast(brightened[:band_end], params)[:bg_rows]

    background = diffused_f[:bg_rows]
    bg_mean = float(background.mean(dtype=np.float64))
    bg_std = float(background.std(dtype=np.float64))
    row_threshold = bg_mean + params.row_sigma * bg_std
    thresholds = np.full(n_rows, row_threshold, np.float32)

    if params.diffusion_method == "fast" and not full_diffusion and n_iter > 0:
        row_max_in = brightened.max(axis=1).astype(np.float32)
        # Rows whose input neighbourhood (n_iter rows each way) could exceed the threshold.
        reach = cv2.dilate(
            row_max_in.reshape(-1, 1), np.ones((2 * n_iter + 1, 1), np.uint8), borderType=cv2.BORDER_REPLICATE
        ).ravel()
        candidates = reach > thresholds
        candidates[:bg_rows] = False
        for start, end in _segments(candidates):
            lo, hi = max(0, start - n_iter), min(n_rows, end + n_iter)
            diffused_f[start:end] = diffuse_fast(brightened[lo:hi], params)[start - lo : end - lo]

    clock.lap("diffuse")
    row_max = diffused_f.max(axis=1)
    occupied_rows = row_max > thresholds
    binarised = np.zeros(raw.shape, np.uint8)
    note = None
    if bg_std == 0 and float(row_max.max(initial=0.0)) <= bg_mean:
        note = "the frame is constant (or empty): nothing stands out from the background"
    rows_idx = np.flatnonzero(occupied_rows)
    if rows_idx.size:
        block = diffused_f[rows_idx]
        mean, std = _row_stats(block)
        pixel_thr = mean + params.pixel_sigma * std
        binarised[rows_idx] = np.where(block > pixel_thr.astype(np.float32)[:, None], 255, 0).astype(np.uint8)
    elif note is None:
        note = "no range row stands out from the background (row test)"

    clock.lap("binarise")
    kernel_rows, kernel_cols = params.closing_kernel(geometry.range_step_m, _beam_step_deg(geometry))
    closed = close(binarised, kernel_rows, kernel_cols) if rows_idx.size else binarised.copy()
    diffused = np.clip(np.rint(diffused_f), 0, 255).astype(np.uint8)
    clock.lap("close")
    return Stages(
        raw,
        brightened,
        diffused,
        binarised,
        closed,
        bg_mean,
        bg_std,
        row_threshold,
        occupied_rows,
        note,
    )


def close(binary: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """Morphological closing with a ``rows`` x ``cols`` rectangle, centred for even sizes too.

    OpenCV anchors a kernel at ``size // 2``; for an even size the dilation then reaches one
    pixel further on one side than the other, and an erosion with the same anchor does not undo
    it, so ``morphologyEx(MORPH_CLOSE)`` moves every region by one pixel. The erosion here uses the
    reflected anchor, as the definition of closing (dilation, then erosion by the reflected
    element) asks, so a closed region stays where it was.
    """
    rows = max(1, min(rows, 2 * binary.shape[0] + 1))
    cols = max(1, min(cols, 2 * binary.shape[1] + 1))
    kernel = np.ones((rows, cols), np.uint8)
    anchor = (cols // 2, rows // 2)
    dilated = cv2.dilate(binary, kernel, anchor=anchor)
    return cv2.erode(dilated, kernel, anchor=(cols - 1 - anchor[0], rows - 1 - anchor[1]))


def odd_size(cells: float) -> int:
    """The odd number of cells nearest below ``cells`` (at least 1): a window that stays centred."""
    return 2 * int(max(cells, 1.0) // 2) + 1


def smoothing_kernel(geometry: SonarGeometry, params: TransferParams) -> tuple[int, int]:
    """(rows, cols) of the resolution-cell average of ``range_method="band"``: odd, so it stays centred."""
    rows = odd_size(params.band_smooth_m / geometry.range_step_m)
    cols = odd_size(params.band_smooth_deg / _beam_step_deg(geometry))
    return min(rows, 2 * (geometry.n_ranges // 2) + 1), min(cols, 2 * (geometry.n_beams // 2) + 1)


def _preprocess_band(
    raw: np.ndarray, brightened: np.ndarray, geometry: SonarGeometry, params: TransferParams, clock: _Clock
) -> Stages:
    """Stages of ``range_method="band"`` (the default preset).

    diffused: the raw frame averaged over about one resolution cell (``band_smooth_m`` x
    ``band_smooth_deg``), which tames speckle correlated over that cell; the transfer reads this
    frame (``Stages.smoothed``, the same uint8 image). The raw frame, not the brightened one:
    brightening clips the strongest echoes at 255, and the band profile compares the bright end
    of the band with its flanks. binarised and closed (the same here): for the reviewer, cells
    of the smoothed frame more than 2 robust standard deviations over their row's median, the
    echoes the band profile can see. brightened is the paper's, for display.
    """
    rows, cols = smoothing_kernel(geometry, params)
    smoothed = cv2.blur(raw, (cols, rows), borderType=cv2.BORDER_REFLECT_101)
    clock.lap("diffuse")
    median, spread = robust_row_stats(smoothed)
    threshold = np.clip(np.floor(median + 2.0 * np.maximum(spread, 0.5)), 0, 255).astype(np.uint8)
    level = np.ascontiguousarray(np.broadcast_to(threshold[:, None], smoothed.shape))
    binarised = cv2.compare(smoothed, level, cv2.CMP_GT)
    clock.lap("binarise")
    bg_rows = background_rows(geometry, params)
    background = raw[:bg_rows]
    bg_mean = float(background.mean(dtype=np.float64))
    bg_std = float(background.std(dtype=np.float64))
    note = None
    if int(raw.max()) == int(raw.min()):
        note = "the frame is constant (or empty): nothing stands out from the background"
    clock.lap("close")
    return Stages(
        raw,
        brightened,
        smoothed,
        binarised,
        binarised,  # no closing in this method: the closed stage is the binarised one
        bg_mean,
        bg_std,
        0.0,
        np.asarray(binarised.max(axis=1) > 0),
        note,
        smoothed,
    )


class _Clock:
    """Accumulates per-stage milliseconds into a dict, or does nothing."""

    def __init__(self, timings: dict[str, float] | None) -> None:
        self.timings = timings
        self.last = time.perf_counter()

    def lap(self, name: str) -> None:
        if self.timings is None:
            return
        now = time.perf_counter()
        self.timings[name] = self.timings.get(name, 0.0) + (now - self.last) * 1e3
        self.last = now


def _beam_step_deg(geometry: SonarGeometry) -> float:
    """Median spacing of neighbouring beams (sine-spaced beams vary by ~2x across the sector)."""
    return float(np.median(np.diff(geometry.bearings_deg)))
