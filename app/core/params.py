"""Every parameter of the KnOTS preprocessing and transfer, typed, with the `paper` and `default` presets.

Sizes come in two forms: pixels (the paper's values, tied to its 1500 x 512 Gemini frames) and
physical units (metres along range, degrees across bearing) which hold across sonar resolutions.
A physical value, when set (not ``None``), wins over its pixel twin; see :meth:`TransferParams.rows`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from dataclasses import dataclass, field, fields
from typing import Any, Literal

from app.core.errors import InputError, Problem

Mapping = Literal["linear", "geometric"]
Conduction = Literal["exp", "rational"]
DiffusionMethod = Literal["reference", "fast"]
ClusterChoice = Literal["nearest", "range_prior"]
RangeMethod = Literal["clusters", "band"]
PresetName = Literal["paper", "default"]

# Every number's range: (lowest, highest, unit and why). The ranges hold what a real sonar can
# need (grids from 1 mm to 10 cm per row, 0.1-2 deg per beam, windows up to 200 m) and keep the
# cost of one transfer bounded: no kernel, window or iteration count can grow without limit.
BOUNDS: dict[str, tuple[float, float, str]] = {
    "brightness_gain": (0.0, 10.0, "gain (0.5 = +50 %)"),
    "contrast_gain": (0.0, 10.0, "gain (0.5 = +50 %)"),
    "diffusion_iterations": (0, 100, "iterations (each costs ~4 ms on a 1500 x 512 frame)"),
    "diffusion_kappa": (0.1, 255.0, "grey levels"),
    "diffusion_step": (0.001, 0.25, "time step; above 0.25 the explicit scheme is unstable"),
    "background_range_m": (0.01, 10.0, "metres"),
    "row_sigma": (0.0, 100.0, "background standard deviations"),
    "pixel_sigma": (0.0, 20.0, "row standard deviations"),
    "closing_px": (1, 101, "pixels"),
    "closing_range_m": (0.001, 2.0, "metres"),
    "closing_bearing_deg": (0.01, 10.0, "degrees"),
    "min_run_rows": (0, 1000, "rows"),
    "min_run_m": (0.0, 5.0, "metres"),
    "outside_px": (0, 200, "beams"),
    "outside_deg": (0.0, 30.0, "degrees"),
    "outside_row_fraction": (0.0, 1.0, "share of a cluster's rows"),
    "prior_tolerance": (0.01, 1.0, "share of the expected range"),
    "prior_sigma": (0.05, 3.0, "natural-log units"),
    "band_smooth_m": (0.0, 0.5, "metres"),
    "band_smooth_deg": (0.0, 5.0, "degrees"),
    "band_percentile": (50.0, 100.0, "percent"),
    "flank_fraction": (0.1, 3.0, "band widths"),
    "profile_smooth_m": (0.0, 1.0, "metres"),
    "seed_sigma": (0.0, 50.0, "profile noise units"),
    "edge_sigma": (0.0, 50.0, "profile noise units"),
    "join_gap_m": (0.0, 2.0, "metres"),
    "min_echo_m": (0.0, 2.0, "metres"),
    "shadow_m": (0.0, 5.0, "metres"),
    "detect_sigma": (0.0, 50.0, "sigmas of the echo's summed contrast"),
    "echo_peak_fraction": (0.0, 1.0, "share of the echo's peak contrast"),
    "min_depth_widths": (0.0, 5.0, "band widths"),
    "depth_stop_sigma": (0.0, 50.0, "profile noise units"),
    "sure_sigma": (0.1, 1000.0, "sigmas of the echo's summed contrast"),
    "window_edge_m": (0.0, 10.0, "metres"),
    "window_edge_factor": (0.0, 1.0, "share of the echo's score"),
    "shadow_weight": (0.0, 10.0, "share of the echo's score"),
    "dark_detect_sigma": (0.0, 1000.0, "sigmas of the dark run's summed contrast"),
    "dark_weight": (0.0, 10.0, "share of a bright echo's score"),
    "dark_front_m": (0.0, 1.0, "metres"),
}
CLASS_SIZE_BOUNDS_M = (0.001, 100.0)


@dataclass(frozen=True)
class TransferParams:
    """All knobs of preprocessing (paper III.B) and transfer (paper III.C).

    Every number has a range (``BOUNDS``; listed at the end of this docstring) and a value outside
    it is refused with that range in the message.
    """

    # Brightness and contrast (paper: "each by 50%"); see docs/engine.md for the formula.
    brightness_gain: float = 0.5
    contrast_gain: float = 0.5
    # Perona-Malik diffusion: the paper gives none of these values.
    diffusion_iterations: int = 10
    diffusion_kappa: float = 30.0  # grey levels (0-255 scale)
    diffusion_step: float = 0.15  # explicit time step (gamma); stable for <= 0.25
    diffusion_conduction: Conduction = "exp"
    diffusion_method: DiffusionMethod = "fast"
    # Deringing and binarisation (paper): background rows, row test, pixel test.
    background_range_m: float = 0.4
    row_sigma: float = 11.0
    pixel_sigma: float = 1.5
    # Morphological closing (square kernel in the paper; centred, see preprocess.close).
    closing_px: int = 18
    closing_range_m: float | None = None
    closing_bearing_deg: float | None = None
    # Range clusters (paper): runs of MORE than this many consecutive nonzero rows.
    min_run_rows: int = 6
    min_run_m: float | None = None
    # A cluster is rejected when its occupancy reaches farther than this outside the band.
    outside_px: int = 10
    outside_deg: float | None = None
    # Share of a cluster's rows that may reach outside before it is rejected (0: any row rejects).
    outside_row_fraction: float = 0.0
    # Optical -> sonar columns.
    mapping: Mapping = "linear"
    # How the range extent is found: "clusters" (paper III.C, the closed image's runs in the band)
    # or "band" (the default: the band's matched contrast profile against its flanks).
    range_method: RangeMethod = "clusters"
    # Which candidate becomes the object: the nearest (paper) or the best scoring, weighted by the
    # range the optical box implies for an object of the class's size when the survey gives one.
    cluster_choice: ClusterChoice = "nearest"
    # Per class, the object's largest extent in metres: supplied by the survey (survey.json
    # "class_sizes_m"), never by a preset. Classes without a size get no range prior.
    class_sizes_m: dict[str, float] = field(default_factory=dict)
    # With the range prior: candidates nearer than this fraction of the expected range are dropped;
    # the prior is log-normal with this spread.
    prior_tolerance: float = 0.15
    prior_sigma: float = 0.3
    # range_method="band": the raw frame averaged over about one resolution cell ...
    band_smooth_m: float = 0.03
    band_smooth_deg: float = 0.7
    # ... per row, this percentile of the band's cells against the same percentile of its flanks
    # (each flank_fraction of the band's width, beside it) ...
    band_percentile: float = 95.0
    flank_fraction: float = 0.5
    # ... smoothed over profile_smooth_m and put in units of its own robust spread; an echo is a
    # run above edge_sigma that reaches seed_sigma, runs joined over join_gap_m, at least
    # min_echo_m long.
    profile_smooth_m: float = 0.05
    seed_sigma: float = 2.0
    edge_sigma: float = 1.0
    join_gap_m: float = 0.1
    min_echo_m: float = 0.03
    # An object above the floor casts an acoustic shadow: over shadow_m behind an echo, the band's
    # median darker than its flanks' adds shadow_weight x that darkness to the echo's score.
    shadow_m: float = 0.3
    shadow_weight: float = 1.0
    # Detection: a run is an echo only when its contrast summed over its rows reaches detect_sigma
    # sigmas of such a sum over noise (sum / sqrt(rows x rows the smoothing correlates)); a band
    # whose every run falls short is a miss (empty water), not a box. On real frames 0-799 a band
    # holds an object the camera saw: 3 keeps 90 % of them overlapped (5.25 kept 76 %) and leaves
    # the doubtful rest to the confidence order (docs/engine.md).
    detect_sigma: float = 3.0
    # An echo's confidence grows with its strength: one of sure_sigma sigmas counts 63 % sure (an
    # echo just past detect_sigma, often a noise blip, about 14 %); see docs/engine.md.
    sure_sigma: float = 20.0
    # An echo's box keeps the rows of its run where the profile is within this share of its peak.
    echo_peak_fraction: float = 0.3
    # An object reaches back in range about as far as it is wide, and its far side echoes weaker
    # than its front: past the echo's rows the box grows, up to min_depth_widths x the band's
    # cross-range width behind its near edge, while the band is not depth_stop_sigma darker than its
    # flanks (where the object's shadow begins). 0 keeps the echo's rows. On real frames 0-799
    # (human masks) 0.9 lifts the mean IOU from 0.62 to 0.65 (docs/engine.md).
    min_depth_widths: float = 0.0
    depth_stop_sigma: float = 1.0
    # An echo starting within window_edge_m of the window's near end (the near field the paper
    # takes as empty, 0.4 m) or ending within it of the far end (cut by the window) scores
    # window_edge_factor of its score: kept, for when the band holds nothing else.
    window_edge_m: float = 0.4
    window_edge_factor: float = 0.2
    # An object that returns less than the lit floor it lies on (soft plastic, a face turned away)
    # shows as a dark shape: a run where the band's median is darker than its flanks', found like an
    # echo, is a candidate when its summed darkness reaches dark_detect_sigma (0: never; shadows and
    # darker patches of floor are common, so it is high), scoring dark_weight x its mass x its
    # trough; a bright run ending within dark_front_m before it is the object's lit front and
    # starts its box. On real frames 0-799 (shampoo and standing bottles, tyres on a lit floor):
    # 0.645 -> 0.665 (docs/engine.md).
    dark_detect_sigma: float = 0.0
    dark_weight: float = 3.0
    dark_front_m: float = 0.05

    def __post_init__(self) -> None:
        problems = self.problems()
        if problems:
            raise InputError(problems)

    def problems(self) -> list[Problem]:
        """Every value out of its valid range, named, with the range."""
        out: list[Problem] = []

        def bad(name: str, message: str) -> None:
            out.append(Problem(message, field=name))

        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) and not math.isfinite(value):
                bad(f.name, f"must be a finite number, got {value}")
        if out:
            return out
        for name, (lo, hi, unit) in BOUNDS.items():
            value = getattr(self, name)
            if value is not None and not lo <= value <= hi:
                bad(name, f"must be in [{lo:g}, {hi:g}] ({unit}), got {value:g}")
        if self.edge_sigma > self.seed_sigma:
            bad("edge_sigma", "must not exceed seed_sigma (an echo's edge is below its core)")
        lo_m, hi_m = CLASS_SIZE_BOUNDS_M
        if not isinstance(self.class_sizes_m, dict) or any(
            not isinstance(k, str) or not isinstance(v, int | float) or not lo_m <= v <= hi_m
            for k, v in self.class_sizes_m.items()
        ):
            bad("class_sizes_m", f"sizes must be metres in [{lo_m:g}, {hi_m:g}] per class name")
        for name, allowed in (
            ("mapping", ("linear", "geometric")),
            ("diffusion_conduction", ("exp", "rational")),
            ("diffusion_method", ("reference", "fast")),
            ("cluster_choice", ("nearest", "range_prior")),
            ("range_method", ("clusters", "band")),
        ):
            if getattr(self, name) not in allowed:
                bad(name, f"must be one of {', '.join(allowed)}")
        return out

    def with_class_sizes(self, sizes_m: dict[str, float]) -> TransferParams:
        """These parameters with a survey's class sizes filled in (sizes already set here win)."""
        if not sizes_m:
            return self
        return dataclasses.replace(self, class_sizes_m={**sizes_m, **self.class_sizes_m})

    # Sizes resolved to pixels for a given grid (range step in metres, beam step in degrees).
    def closing_kernel(self, range_step_m: float, beam_step_deg: float) -> tuple[int, int]:
        """(rows, cols) of the closing kernel."""
        rows = (
            self.closing_px
            if self.closing_range_m is None
            else _at_least_one(self.closing_range_m / range_step_m)
        )
        cols = (
            self.closing_px
            if self.closing_bearing_deg is None
            else _at_least_one(self.closing_bearing_deg / beam_step_deg)
        )
        return rows, cols

    def min_run(self, range_step_m: float) -> int:
        return self.min_run_rows if self.min_run_m is None else int(round(self.min_run_m / range_step_m))

    def outside(self, beam_step_deg: float) -> int:
        return self.outside_px if self.outside_deg is None else int(round(self.outside_deg / beam_step_deg))

    def to_dict(self) -> dict[str, Any]:
        return {
            f.name: (dict(v) if isinstance(v := getattr(self, f.name), dict) else v) for f in fields(self)
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, base: TransferParams | None = None) -> TransferParams:
        """Build from a dict (as stored with a job); unknown names and wrong types raise, named."""
        if not isinstance(data, dict):
            raise InputError("parameters must be a JSON object", field="params")
        known = {f.name: f for f in fields(cls)}
        hints = typing.get_type_hints(cls)
        values = (base or cls()).to_dict()
        problems: list[Problem] = []
        for name, value in data.items():
            if name not in known:
                # A blank name still gets a field the user can see ('' or ' ', quoted).
                where = name if name.strip() else repr(name)
                problems.append(Problem(f"unknown parameter; known: {', '.join(sorted(known))}", field=where))
                continue
            try:
                values[name] = _coerce(value, hints[name])
            except ValueError as exc:
                problems.append(Problem(str(exc), field=name))
        if problems:
            raise InputError(problems)
        return cls(**values)

    def with_overrides(self, overrides: dict[str, str]) -> TransferParams:
        """Apply ``NAME=VALUE`` strings (from ``--param``); values are parsed by the field's type."""
        parsed: dict[str, Any] = {}
        for name, text in overrides.items():
            parsed[name] = _parse_text(text)
        return TransferParams.from_dict(parsed, base=self)


def _at_least_one(value: float) -> int:
    return max(1, int(round(value)))


def _parse_text(text: Any) -> Any:
    if not isinstance(text, str):
        return text
    stripped = text.strip()
    if stripped.lower() in ("none", "null"):
        return None
    try:
        return json.loads(stripped)
    except json.JSONDecodeError:
        return stripped


def _coerce(value: Any, hint: Any) -> Any:
    """Check a value against a field's type hint, converting int -> float where harmless."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(hint)
        if value is None and type(None) in options:
            return None
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return _coerce(value, option)
            except ValueError as exc:
                errors.append(str(exc))
        raise ValueError(errors[0] if errors else f"bad value {value!r}")
    if origin is Literal:
        allowed = typing.get_args(hint)
        if value not in allowed:
            raise ValueError(f"must be one of {', '.join(map(str, allowed))}, got {value!r}")
        return value
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise ValueError(f"must be true or false, got {value!r}")
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int | float) or float(value) != int(value):
            raise ValueError(f"must be an integer, got {value!r}")
        return int(value)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise ValueError(f"must be a finite number, got {value!r}")
        return float(value)
    if origin is dict:
        if not isinstance(value, dict) or not all(
            isinstance(k, str) and isinstance(v, int | float) and not isinstance(v, bool)
            for k, v in value.items()
        ):
            raise ValueError('must be an object of class name -> metres, e.g. {"pot": 0.4}')
        return {k: float(v) for k, v in value.items()}
    raise ValueError(f"unsupported type {hint}")


_PAPER = TransferParams()

# `default`: measured on real ARIS frames (docs/engine.md says how it was tuned). Only the
# stages it reads run: brighten (display), the smoothed frame, the band profile.
_DEFAULT = dataclasses.replace(
    _PAPER,
    diffusion_iterations=0,
    mapping="geometric",
    range_method="band",
    cluster_choice="range_prior",
    min_depth_widths=0.9,
    dark_detect_sigma=15.0,
)

# The presets in one table.
PRESETS: dict[str, TransferParams] = {"paper": _PAPER, "default": _DEFAULT}


def preset(name: PresetName | str) -> TransferParams:
    """The named parameter set: ``paper`` (every value the paper gives) or ``default`` (best measured)."""
    if name in PRESETS:
        return PRESETS[name]
    raise InputError(f"unknown preset {name!r}; use 'paper' or 'default'", field="preset")


def _bounds_table() -> str:
    lines = ["", "    Ranges:", ""]
    lines += [f"    - ``{name}``: [{lo:g}, {hi:g}] {unit}" for name, (lo, hi, unit) in BOUNDS.items()]
    lines.append(
        f"    - ``class_sizes_m`` values: [{CLASS_SIZE_BOUNDS_M[0]:g}, {CLASS_SIZE_BOUNDS_M[1]:g}] metres"
    )
    return "\n".join(lines) + "\n"


TransferParams.__doc__ = (TransferParams.__doc__ or "") + _bounds_table()
