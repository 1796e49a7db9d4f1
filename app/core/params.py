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
Binarisation = Literal["paper", "robust"]
BoxRows = Literal["component", "cluster"]
RangeMethod = Literal["clusters", "profile", "blob"]
PresetName = Literal["paper", "default"]
SideTest = Literal["either", "both", "shared"]

# Largest extent of each class in metres (pot 0.4 x 0.4 x 0.3 m, pan 0.5 x 0.3 x 0.1 m, a diver ~1.7 m).
CLASS_SIZES_M: dict[str, float] = {"pot": 0.4, "pan": 0.5, "person": 1.7}


@dataclass(frozen=True)
class TransferParams:
    """All knobs of preprocessing (paper III.B) and transfer (paper III.C)."""

    # Brightness and contrast (paper: "each by 50%"); see docs/engine.md for the formula.
    brightness_gain: float = 0.5
    contrast_gain: float = 0.5
    # Perona-Malik diffusion: the paper gives none of these values.
    diffusion_iterations: int = 10
    diffusion_kappa: float = 30.0  # grey levels (0-255 scale)
    diffusion_step: float = 0.15  # explicit time step (gamma); stable for <= 0.25
    diffusion_conduction: Conduction = "exp"
    diffusion_method: DiffusionMethod = "fast"
    # Deringing and binarisation.
    background_range_m: float = 0.4
    row_sigma: float = 11.0
    pixel_sigma: float = 1.5
    # "paper": the tests above. "robust": per row, a pixel is occupied above the row's median plus
    # robust_sigma robust standard deviations (from its quartiles, before diffusion) and above
    # peak_fraction of the way from the median to the row's peak (deringing relative to the peak).
    binarisation: Binarisation = "paper"
    robust_sigma: float = 4.0
    peak_fraction: float = 0.0
    # Morphological closing (square kernel in the paper).
    closing_px: int = 18
    closing_range_m: float | None = None
    closing_bearing_deg: float | None = None
    # Range clusters: runs of MORE than this many consecutive nonzero rows.
    min_run_rows: int = 6
    min_run_m: float | None = None
    # A cluster is rejected when its occupancy reaches farther than this outside the band.
    outside_px: int = 10
    outside_deg: float | None = None
    # Share of a cluster's rows that may reach outside before it is rejected (0: any row rejects).
    outside_row_fraction: float = 0.0
    # Optical -> sonar columns.
    mapping: Mapping = "linear"
    # Which surviving cluster becomes the object.
    cluster_choice: ClusterChoice = "nearest"
    class_sizes_m: dict[str, float] = field(default_factory=lambda: dict(CLASS_SIZES_M))
    # Per class, the largest extent the object shows the camera, for the range prior only (a pot's
    # box spans its 0.5 m diagonal); classes not named use class_sizes_m.
    prior_sizes_m: dict[str, float] = field(default_factory=dict)
    # With the range prior, clusters nearer than this fraction of the expected range are distrusted.
    prior_tolerance: float = 0.5
    # Spread of the log-normal range prior and how much a cluster's evidence counts against it.
    prior_sigma: float = 0.3
    prior_evidence_power: float = 1.0
    # Trim the chosen component to the band widened by this many degrees (None: keep the whole component).
    trim_bearing_deg: float | None = None
    # Join range clusters separated by at most this gap (None: the paper's consecutive rows only).
    merge_gap_m: float | None = None
    # With a profile: the join gap as a fraction of the class size instead (None: use merge_gap_m).
    merge_gap_per_size: float | None = None
    # Per class, the join gap in metres, replacing both of the above for that class.
    merge_gap_by_class_m: dict[str, float] = field(default_factory=dict)
    # The box's range extent: the chosen connected component's (paper) or the chosen cluster's.
    box_rows: BoxRows = "component"
    # How the range extent is found: the paper's clusters of the closed image, or the band's contrast
    # profile (mean, in robust row sigmas, of the brightened band over the row's median, smoothed
    # over profile_smooth_m), which also catches weak returns that binarisation breaks up.
    range_method: RangeMethod = "clusters"
    profile_sigma: float = 0.6
    # Per class, a profile threshold that replaces profile_sigma (a diver's echo is spread over
    # more rows and beams, so its mean contrast per cell is lower than a pot's glint).
    profile_sigma_by_class: dict[str, float] = field(default_factory=dict)
    profile_smooth_m: float = 0.1
    # Reject a profile segment whose contrast just outside the band reaches this share of its own.
    profile_outside_ratio: float = 0.8
    # With a profile, a segment longer than this many times its class's size is cut to the
    # strongest stretch of that length (None: keep it whole).
    max_extent_factor: float | None = None
    # With a profile, trim the chosen segment to the rows above this fraction of its peak (0: off).
    profile_peak_fraction: float = 0.0
    # With a profile: once the range is chosen, fit the box to the object's own returns, searching
    # columns up to this many degrees outside the band (None: the box spans the band's columns),
    # keeping the columns, then rows, whose contrast (smoothed over refine_smooth_deg across the
    # beams) is above refine_fraction of the peak.
    refine_margin_deg: float | None = None
    refine_smooth_deg: float = 0.5
    refine_fraction: float = 0.3
    refine_row_fraction: float = 0.3
    # range_method="blob": the brightened frame averaged over blob_smooth_m x blob_smooth_deg, in
    # robust row sigmas over the row median, then in units of that map's own noise (its robust
    # spread over the frame), is thresholded with hysteresis: an echo reaches blob_seed_sigma
    # somewhere and extends over the connected cells above blob_edge_sigma.
    blob_smooth_m: float = 0.05
    blob_smooth_deg: float = 0.5
    blob_seed_sigma: float = 6.9
    blob_edge_sigma: float = 4.1
    blob_margin_deg: float = 1.5
    blob_min_m: float = 0.03
    # Reject an echo when its contrast beside the band is high on "either" side or on "both"
    # ("shared": either side when another optical box's band overlaps this one, else both).
    blob_side_test: SideTest = "both"
    # An echo failing that test is kept with its score times this factor, not rejected (0: rejected).
    blob_spill_factor: float = 0.0
    # With the range prior: the nearest cluster scoring at least this share of the best one is
    # chosen (0: the best one), as what the camera shows is the nearest object on its line of sight.
    prior_nearest_fraction: float = 0.0
    # ... counting only echoes at most this many metres before the best one (None: any).
    prior_nearest_within_m: float | None = None
    # range_method="blob": an echo's score is multiplied by (its bearing overlap with the optical
    # band, as a 1-D IOU) to this power (0: not at all).
    band_fit_power: float = 0.0
    # range_method="blob", classes whose clusters are not joined: a run holding two echo cores is
    # cut at the weakest row between them when that row is below this share of the weaker core's
    # peak (0: never cut).
    split_valley_ratio: float = 0.0

    def __post_init__(self) -> None:
        problems = self.problems()
        if problems:
            raise InputError(problems)

    def problems(self) -> list[Problem]:
        """Every value out of its valid range, named."""
        out: list[Problem] = []

        def bad(name: str, message: str) -> None:
            out.append(Problem(message, field=name))

        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) and not math.isfinite(value):
                bad(f.name, f"must be a finite number, got {value}")
        if out:
            return out
        if not 0 <= self.brightness_gain <= 10:
            bad("brightness_gain", "must be in [0, 10]")
        if not 0 <= self.contrast_gain <= 10:
            bad("contrast_gain", "must be in [0, 10]")
        if not 0 <= self.diffusion_iterations <= 500:
            bad("diffusion_iterations", "must be an integer in [0, 500]")
        if self.diffusion_kappa <= 0:
            bad("diffusion_kappa", "must be positive (grey levels)")
        if not 0 < self.diffusion_step <= 0.25:
            bad("diffusion_step", "must be in (0, 0.25]; larger steps make the explicit scheme unstable")
        if self.background_range_m <= 0:
            bad("background_range_m", "must be positive (metres)")
        if self.row_sigma < 0 or self.pixel_sigma < 0:
            bad("row_sigma" if self.row_sigma < 0 else "pixel_sigma", "must not be negative")
        if self.closing_px < 1:
            bad("closing_px", "must be at least 1")
        for name in (
            "closing_range_m",
            "closing_bearing_deg",
            "min_run_m",
            "outside_deg",
            "trim_bearing_deg",
            "merge_gap_m",
            "max_extent_factor",
            "merge_gap_per_size",
            "refine_margin_deg",
            "prior_nearest_within_m",
        ):
            value = getattr(self, name)
            if value is not None and value < 0:
                bad(name, "must not be negative")
        if self.min_run_rows < 0 or self.outside_px < 0:
            bad("min_run_rows" if self.min_run_rows < 0 else "outside_px", "must not be negative")
        if not 0 <= self.peak_fraction < 1:
            bad("peak_fraction", "must be in [0, 1)")
        for name in ("refine_fraction", "refine_row_fraction", "prior_nearest_fraction", "blob_spill_factor"):
            if not 0 <= getattr(self, name) < 1:
                bad(name, "must be in [0, 1)")
        if self.refine_smooth_deg <= 0:
            bad("refine_smooth_deg", "must be positive (degrees)")
        if self.robust_sigma < 0:
            bad("robust_sigma", "must not be negative")
        if not 0 <= self.outside_row_fraction <= 1:
            bad("outside_row_fraction", "must be in [0, 1]")
        if not 0 < self.prior_tolerance <= 1:
            bad("prior_tolerance", "must be in (0, 1]")
        if any((not isinstance(v, int | float)) or v < 0 for v in self.merge_gap_by_class_m.values()):
            bad("merge_gap_by_class_m", "gaps must be non-negative metres")
        for name in ("class_sizes_m", "prior_sizes_m"):
            if any((not isinstance(v, int | float)) or v <= 0 for v in getattr(self, name).values()):
                bad(name, "sizes must be positive metres")
        if any((not isinstance(v, int | float)) or v < 0 for v in self.profile_sigma_by_class.values()):
            bad("profile_sigma_by_class", "thresholds must be non-negative numbers")
        for name, allowed in (
            ("mapping", ("linear", "geometric")),
            ("diffusion_conduction", ("exp", "rational")),
            ("diffusion_method", ("reference", "fast")),
            ("cluster_choice", ("nearest", "range_prior")),
            ("binarisation", ("paper", "robust")),
            ("box_rows", ("component", "cluster")),
            ("range_method", ("clusters", "profile", "blob")),
            ("blob_side_test", ("either", "both", "shared")),
        ):
            if getattr(self, name) not in allowed:
                bad(name, f"must be one of {', '.join(allowed)}")
        return out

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

    def merge_gap(self, label: str) -> float:
        """The largest gap (metres) joined inside one range cluster of an object of this class."""
        if label in self.merge_gap_by_class_m:
            return self.merge_gap_by_class_m[label]
        if self.merge_gap_per_size is not None and label in self.class_sizes_m:
            return self.merge_gap_per_size * self.class_sizes_m[label]
        return self.merge_gap_m or 0.0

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
                problems.append(Problem(f"unknown parameter; known: {', '.join(sorted(known))}", field=name))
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

# `default`: measured on simulated surveys against truth (docs/engine.md lists the numbers).
_DEFAULT = dataclasses.replace(
    _PAPER,
    diffusion_iterations=0,
    diffusion_step=0.25,
    closing_range_m=0.24,
    closing_bearing_deg=2.5,
    min_run_m=0.08,
    outside_deg=1.5,
    outside_row_fraction=0.3,
    mapping="geometric",
    cluster_choice="range_prior",
    binarisation="robust",
    range_method="blob",
    prior_nearest_fraction=0.2,
    prior_nearest_within_m=0.5,
    band_fit_power=1.0,
    # A pot turned on its line shows the camera the 0.57 m diagonal of its 0.4 m square.
    prior_sizes_m={"pot": 0.57},
    prior_tolerance=0.15,
    blob_smooth_deg=0.8,
    blob_side_test="shared",
    # A diver's echo breaks up over limbs, tank and fins; a pot's or a pan's is one rigid body, and
    # what lies just behind it in range (the mooring's line and weight) is another echo.
    merge_gap_by_class_m={"person": 0.3},
    # ... and where a pot's echo touches its weight's, the two are cut apart at the dip between them.
    split_valley_ratio=0.3,
    # An echo that continues beside the band may be an object with a neighbour next to it: it is
    # kept, at 0.05 of its score, for when the band holds nothing better.
    blob_spill_factor=0.05,
    max_extent_factor=1.0,
    # The values below serve range_method="profile" (the previous default, kept for comparison:
    # range_method=profile diffusion_iterations=2 merge_gap_per_size=0.1 prior_tolerance=0.5).
    refine_margin_deg=1.5,
    refine_fraction=0.1,
    refine_row_fraction=0.1,
    profile_sigma=1.3,
    profile_sigma_by_class={"person": 0.4},
)


def preset(name: PresetName | str) -> TransferParams:
    """The named parameter set: ``paper`` (every value the paper gives) or ``default`` (best measured)."""
    if name == "paper":
        return _PAPER
    if name == "default":
        return _DEFAULT
    raise InputError(f"unknown preset {name!r}; use 'paper' or 'default'", field="preset")
