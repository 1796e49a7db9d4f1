"""Options of the survey simulator, mirrored one to one by ``knots simulate``."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Literal

from app.core.errors import InputError, ProblemList

CLASSES: tuple[str, ...] = ("person", "pot", "pan")
# The longest side of each class's box in its own frame (m), written to survey.json: the pot is a
# 0.4 x 0.4 x 0.3 m cylinder, the pan 0.5 x 0.3 x 0.1 m with its handle, a diver 2.0 m from head
# to fin tips (tests/core/sim/test_survey.py measures them on the scene).
CLASS_SIZES_M: dict[str, float] = {"person": 2.0, "pot": 0.4, "pan": 0.5}

Scenario = Literal["default", "same-bearing", "beyond-optical", "fov-edge", "clutter", "low-snr", "hard"]


@dataclass(frozen=True)
class SimConfig:
    """Everything that determines a simulated survey; the same config and seed give the same bytes."""

    pairs: int = 200
    seed: int = 0
    name: str = "simulated survey"
    # Optical camera (raw frames; the lens distortion is applied at render time).
    optical_width: int = 640
    optical_height: int = 480
    optical_hfov_deg: float = 95.0
    k1: float = -0.30
    k2: float = 0.08
    optical_rate_hz: float = 20.0
    optical_format: Literal["jpg", "png"] = "jpg"
    # Sonar.
    n_beams: int = 512
    n_ranges: int = 1500
    sonar_fov_deg: float = 90.0
    spacing: Literal["sine", "uniform"] = "sine"
    range_max_m: float = 20.0
    vertical_aperture_deg: float = 20.0
    beamwidth_deg: float = 1.0
    sonar_rate_min_hz: float = 7.5
    sonar_rate_max_hz: float = 11.0
    elevation_samples: int = 128
    pulse_m: float = 0.025
    sidelobe_db: float = -20.0
    # Echoes nearer than this are blanked (the transmitter's ring-down); the band holds noise only.
    blanking_m: float = 0.4
    snr_db: float = 30.0
    # Receiver gain across beams: roll-off at the sector's edges and a fixed ripple between beams.
    edge_loss_db: float = 2.0
    beam_ripple_db: float = 0.8
    # Independent speckle looks averaged per frame (1 = fully developed speckle).
    speckle_looks: int = 1
    # Volume reverberation of the water column (plankton, bubbles, particles) after the TVG, in dB
    # relative to a broadside pot at 3 m (the reference of snr_db).
    volume_db: float = -70.0
    # Incoherent averaging of the sonar's range samples into each output bin, over this length (m;
    # 0 = one sample per bin): the envelope is sampled finer than the bins and averaged into them.
    range_average_m: float = 0.0
    # The display's 8-bit mapping: value = 255 (I / I_full) ** (gamma / 2), I_full the intensity
    # shown at full scale (dB relative to a broadside pot at 3 m); gamma 1 = linear in amplitude.
    display_gamma: float = 0.5
    display_top_db: float = -10.0
    # Mounting: both sensors tilted down, camera below the sonar (body axes right, forward, up).
    tilt_deg: float = 45.0
    lever_arm_m: tuple[float, float, float] = (0.0, 0.02, -0.10)
    yaw_offset_deg: float = 0.0
    # Scene.
    water_depth_m: float = 3.5
    mooring_spacing_m: tuple[float, float] = (5.0, 10.0)
    object_drop_m: tuple[float, float] = (2.0, 3.0)
    auv_depth_m: tuple[float, float] = (0.0, 1.0)
    auv_speed_mps: float = 1.0
    divers: int = 2
    turbidity: float = 0.15
    # Scenario knobs (fractions of approach legs, or strengths).
    same_bearing: float = 0.0
    fov_edge: float = 0.15
    clutter: float = 0.0
    # Detector-like optical labels and human-like manual sonar labels.
    optical_jitter: float = 0.04
    # The paper's detector (mAP50 0.985, Fig. 5): misses, false boxes and pot/pan swaps of ~1-2 %.
    optical_miss_rate: float = 0.015
    optical_false_rate: float = 0.02
    optical_confusion: float = 0.01
    manual_fraction: float = 0.15
    manual_jitter_px: float = 1.5
    calibration_images: int = 14
    # Error of the written camera.json against the true lens, in multiples of a typical
    # calibration's (fx, fy 1 %, principal point 3 px at 640 px, k1 0.01, k2 0.005); 0 = exact.
    calibration_error: float = 1.0
    workers: int = 0

    def validate(self) -> None:
        """Raise an InputError naming every option that is out of range."""
        problems = ProblemList()

        def need(ok: bool, name: str, message: str) -> None:
            if not ok:
                problems.add(message, field=name.replace("_", "-"))

        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) and not math.isfinite(value):
                problems.add(f"must be a finite number, got {value}", field=f.name.replace("_", "-"))
        need(self.pairs >= 1, "pairs", f"needs at least 1 pair, got {self.pairs}")
        need(
            16 <= self.optical_width <= 4096 and 16 <= self.optical_height <= 4096,
            "optical_width",
            "optical frames must be 16..4096 px on each side",
        )
        need(40 <= self.optical_hfov_deg <= 150, "optical_hfov_deg", "optical HFOV must be 40..150 degrees")
        need(-0.6 <= self.k1 <= 0.3, "k1", "k1 must be in -0.6..0.3 (the lens would fold over)")
        need(4 <= self.n_beams <= 2048, "n_beams", f"n_beams must be 4..2048, got {self.n_beams}")
        need(64 <= self.n_ranges <= 4096, "n_ranges", f"n_ranges must be 64..4096, got {self.n_ranges}")
        need(20 <= self.sonar_fov_deg <= 130, "sonar_fov_deg", "sonar FOV must be 20..130 degrees")
        need(self.spacing in ("sine", "uniform"), "spacing", "spacing must be 'sine' or 'uniform'")
        need(2 <= self.range_max_m <= 120, "range_max_m", "range-max-m must be 2..120 m")
        need(
            0 < self.sonar_rate_min_hz <= self.sonar_rate_max_hz <= 60,
            "sonar_rate_min_hz",
            "need 0 < sonar-rate-min-hz <= sonar-rate-max-hz <= 60",
        )
        need(1 <= self.optical_rate_hz <= 120, "optical_rate_hz", "optical rate must be 1..120 Hz")
        need(8 <= self.elevation_samples <= 512, "elevation_samples", "elevation samples must be 8..512")
        need(
            self.blanking_m >= 0 and self.blanking_m * 4 < self.range_max_m,
            "blanking_m",
            "blanking-m must be 0 or more and under a quarter of range-max-m",
        )
        need(0.05 <= self.beamwidth_deg <= 10, "beamwidth_deg", "beamwidth-deg must be 0.05..10 degrees")
        need(0.001 <= self.pulse_m <= 1, "pulse_m", "pulse-m (range resolution) must be 0.001..1 m")
        need(
            1 <= self.vertical_aperture_deg <= 60,
            "vertical_aperture_deg",
            "vertical aperture must be 1..60 degrees",
        )
        need(-60 <= self.sidelobe_db <= -3, "sidelobe_db", "sidelobe-db must be -60..-3 dB")
        need(0 <= self.edge_loss_db <= 20, "edge_loss_db", "edge-loss-db must be 0..20 dB")
        need(0 <= self.beam_ripple_db <= 6, "beam_ripple_db", "beam-ripple-db must be 0..6 dB")
        need(1 <= self.speckle_looks <= 16, "speckle_looks", "speckle-looks must be 1..16")
        need(-120 <= self.volume_db <= 0, "volume_db", "volume-db must be -120..0 dB")
        need(0 <= self.range_average_m <= 1, "range_average_m", "range-average-m must be 0..1 m")
        need(0.1 <= self.display_gamma <= 2, "display_gamma", "display-gamma must be 0.1..2")
        need(-40 <= self.display_top_db <= 40, "display_top_db", "display-top-db must be -40..40 dB")
        need(0 <= self.calibration_error <= 5, "calibration_error", "calibration-error must be 0..5")
        need(0 <= self.tilt_deg <= 80, "tilt_deg", "tilt must be 0..80 degrees")
        need(1 <= self.water_depth_m <= 50, "water_depth_m", "water depth must be 1..50 m")
        need(0 <= self.divers <= 8, "divers", "divers must be 0..8")
        need(0 <= self.turbidity <= 5, "turbidity", "turbidity (1/m) must be 0..5")
        need(-20 <= self.snr_db <= 80, "snr_db", "snr must be -20..80 dB")
        for name in ("same_bearing", "fov_edge", "optical_miss_rate", "optical_confusion", "manual_fraction"):
            need(0 <= getattr(self, name) <= 1, name, f"{name.replace('_', '-')} must be a fraction 0..1")
        need(0 <= self.clutter <= 5, "clutter", "clutter must be 0..5")
        need(
            0 <= self.optical_false_rate <= 5,
            "optical_false_rate",
            "optical false rate must be 0..5 per frame",
        )
        need(
            0 <= self.optical_jitter <= 0.5, "optical_jitter", "optical jitter must be 0..0.5 of the box size"
        )
        need(0 <= self.calibration_images <= 60, "calibration_images", "calibration images must be 0..60")
        need(
            self.mooring_spacing_m[0] <= self.mooring_spacing_m[1],
            "mooring_spacing_m",
            "spacing range reversed",
        )
        need(
            0 < self.object_drop_m[0] <= self.object_drop_m[1] < self.water_depth_m - 0.3,
            "object_drop_m",
            "objects must hang between the surface and the seabed",
        )
        need(
            0 <= self.auv_depth_m[0] <= self.auv_depth_m[1] < self.water_depth_m - 1.0,
            "auv_depth_m",
            "the AUV must run at least 1 m above the seabed",
        )
        need(0.1 <= self.auv_speed_mps <= 5, "auv_speed_mps", "AUV speed must be 0.1..5 m/s")
        need(self.optical_format in ("jpg", "png"), "optical_format", "optical format must be jpg or png")
        problems.raise_if_any()

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data.pop("workers")
        return data


SCENARIOS: dict[str, dict[str, Any]] = {
    "default": {},
    "same-bearing": {"same_bearing": 0.8, "divers": 2},
    "beyond-optical": {"turbidity": 1.6},
    "fov-edge": {"fov_edge": 0.8},
    "clutter": {"clutter": 2.5},
    "low-snr": {"snr_db": 14.0},
    "hard": {"same_bearing": 0.4, "fov_edge": 0.4, "clutter": 1.5, "snr_db": 20.0, "turbidity": 0.6},
}


def apply_scenario(config: SimConfig, scenario: str, *, explicit: set[str] | None = None) -> SimConfig:
    """Set a scenario's knobs, keeping any option the user gave explicitly."""
    if scenario not in SCENARIOS:
        raise InputError(
            f"unknown scenario {scenario!r}; choose one of {', '.join(SCENARIOS)}", field="scenario"
        )
    explicit = explicit or set()
    changes = {k: v for k, v in SCENARIOS[scenario].items() if k not in explicit}
    return replace(config, **changes)
