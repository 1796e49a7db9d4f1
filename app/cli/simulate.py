"""`knots simulate`: write a simulated survey bundle with ground truth."""

from __future__ import annotations

from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import typer

from app.cli.base import cli, friendly_errors

SCENARIO_HELP = (
    "default | same-bearing (a diver on an object's line of sight) | beyond-optical (turbid water) | "
    "fov-edge | clutter (strong seabed clutter) | low-snr | hard (a mix)"
)


@cli.command()
@friendly_errors
def simulate(
    out: Path = typer.Argument(..., help="Folder to create for the bundle (must not exist or be empty)."),
    pairs: int = typer.Option(200, help="Number of sonar frames (each gets its nearest optical frame)."),
    seed: int = typer.Option(0, help="Random seed; the same seed and options give identical bytes."),
    scenario: str = typer.Option("default", help=SCENARIO_HELP),
    name: str = typer.Option("simulated survey", help="Survey name written to survey.json."),
    optical_width: int = typer.Option(640, help="Optical frame width (px)."),
    optical_height: int = typer.Option(480, help="Optical frame height (px)."),
    optical_hfov_deg: float = typer.Option(95.0, help="Horizontal field of view of the raw optical frame."),
    k1: float = typer.Option(-0.30, help="Radial distortion k1 of the lens."),
    k2: float = typer.Option(0.08, help="Radial distortion k2 of the lens."),
    optical_format: str = typer.Option("jpg", help="jpg or png."),
    n_beams: int = typer.Option(512, "--beams", "--n-beams", help="Sonar beams."),
    n_ranges: int = typer.Option(1500, "--ranges", "--n-ranges", help="Sonar range bins."),
    sonar_fov_deg: float = typer.Option(
        90.0, "--fov-deg", "--sonar-fov-deg", help="Sonar horizontal field of view (deg, 20..130)."
    ),
    spacing: str = typer.Option("sine", help="Beam spacing: sine (Gemini default) or uniform."),
    range_max_m: float = typer.Option(20.0, help="Sonar range setting (m)."),
    beamwidth_deg: float = typer.Option(1.0, help="Horizontal (half-power) width of one beam (deg)."),
    pulse_m: float = typer.Option(0.025, help="Range resolution: the pulse length after compression (m)."),
    vertical_aperture_deg: float = typer.Option(20.0, help="Sonar vertical beamwidth (deg)."),
    sidelobe_db: float = typer.Option(
        -20.0, help="Level of the first across-beam sidelobe (dB; -13.3 = unwindowed)."
    ),
    blanking_m: float = typer.Option(
        0.4, help="Near-field blanking: echoes nearer than this are dropped, the band holds noise only (m)."
    ),
    edge_loss_db: float = typer.Option(
        2.0, help="Receiver gain loss at the edges of the sector (dB, quadratic in bearing)."
    ),
    beam_ripple_db: float = typer.Option(
        0.8, help="Standard deviation of the fixed gain ripple between beams (dB)."
    ),
    speckle_looks: int = typer.Option(
        1, help="Independent speckle looks averaged per frame (1 = fully developed speckle)."
    ),
    volume_db: float = typer.Option(
        -70.0, help="Volume reverberation of the water column, dB relative to a broadside pot at 3 m."
    ),
    range_average_m: float = typer.Option(
        0.0, help="Range samples averaged (in intensity) over this window into each bin (m; 0 = none)."
    ),
    display_gamma: float = typer.Option(
        0.5, help="Display gamma on amplitude: 8-bit value = 255 (I / I_full) ** (gamma / 2); 1 = linear."
    ),
    display_top_db: float = typer.Option(
        -10.0, help="Intensity shown at full scale (the display gain), dB relative to a broadside pot at 3 m."
    ),
    snr_db: float = typer.Option(
        None, help="Echo of a pot at 3 m over the noise floor there (dB); default 30."
    ),
    turbidity: float = typer.Option(None, help="Optical beam attenuation by particles (1/m); default 0.15."),
    same_bearing: float = typer.Option(
        None, help="Fraction of approaches with a diver on the object's bearing."
    ),
    fov_edge: float = typer.Option(
        None, help="Fraction of approaches that pass objects at the edge of view."
    ),
    clutter: float = typer.Option(None, help="Seabed clutter strength (0 = plain sand, 2-3 = rocky)."),
    divers: int = typer.Option(None, help="Number of divers in the water (default 2)."),
    tilt_deg: float = typer.Option(45.0, help="Downward tilt of camera and sonar (deg)."),
    yaw_offset_deg: float = typer.Option(0.0, help="Sonar boresight minus camera boresight (deg)."),
    lever_arm_m: str = typer.Option(
        "0,0.02,-0.10", help="Camera position from the sonar: right,forward,up (m)."
    ),
    optical_jitter: float = typer.Option(
        0.04, help="Detector box-edge jitter, as a fraction of the box size."
    ),
    optical_miss_rate: float = typer.Option(
        0.015, help="Detector miss rate for clearly visible objects (the paper's model: ~1-2 %)."
    ),
    optical_false_rate: float = typer.Option(0.02, help="Detector false boxes per frame."),
    optical_confusion: float = typer.Option(0.01, help="Probability that the detector swaps pot and pan."),
    manual_fraction: float = typer.Option(0.15, help="Fraction of sonar frames with manual (human) labels."),
    calibration_images: int = typer.Option(14, help="Checkerboard views under calibration/."),
    calibration_error: float = typer.Option(
        1.0,
        help="Error of camera.json against the true lens (kept in truth/camera.json), in typical "
        "calibration errors: fx 1 %, principal point 3 px at 640 px, k1 0.01 (0 = exact).",
    ),
    workers: int = typer.Option(0, help="Processes (0 = one per core)."),
) -> None:
    """Simulate a paired optical + forward-looking-sonar survey with ground truth."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from app.core.errors import InputError
    from app.core.sim import SimConfig, apply_scenario, simulate_survey
    from app.core.sim.survey import check_output

    try:
        arm = tuple(float(v) for v in lever_arm_m.split(","))
    except ValueError:
        raise InputError(
            f"expected three numbers like 0,0.02,-0.10, got {lever_arm_m!r}", field="lever-arm-m"
        ) from None
    if len(arm) != 3:
        raise InputError(f"expected three numbers right,forward,up, got {lever_arm_m!r}", field="lever-arm-m")
    given: dict[str, Any] = dict(
        pairs=pairs,
        seed=seed,
        name=name,
        optical_width=optical_width,
        optical_height=optical_height,
        optical_hfov_deg=optical_hfov_deg,
        k1=k1,
        k2=k2,
        optical_format=optical_format,
        n_beams=n_beams,
        n_ranges=n_ranges,
        sonar_fov_deg=sonar_fov_deg,
        spacing=spacing,
        range_max_m=range_max_m,
        beamwidth_deg=beamwidth_deg,
        pulse_m=pulse_m,
        vertical_aperture_deg=vertical_aperture_deg,
        sidelobe_db=sidelobe_db,
        blanking_m=blanking_m,
        edge_loss_db=edge_loss_db,
        beam_ripple_db=beam_ripple_db,
        speckle_looks=speckle_looks,
        volume_db=volume_db,
        range_average_m=range_average_m,
        display_gamma=display_gamma,
        display_top_db=display_top_db,
        tilt_deg=tilt_deg,
        yaw_offset_deg=yaw_offset_deg,
        lever_arm_m=arm,
        optical_jitter=optical_jitter,
        optical_miss_rate=optical_miss_rate,
        optical_false_rate=optical_false_rate,
        optical_confusion=optical_confusion,
        manual_fraction=manual_fraction,
        calibration_images=calibration_images,
        calibration_error=calibration_error,
        workers=workers,
    )
    knobs: dict[str, Any] = dict(
        snr_db=snr_db,
        turbidity=turbidity,
        same_bearing=same_bearing,
        fov_edge=fov_edge,
        clutter=clutter,
        divers=divers,
    )
    explicit = {k for k, v in knobs.items() if v is not None}
    known = {f.name for f in fields(SimConfig)}
    config = SimConfig(**{k: v for k, v in given.items() if k in known})
    config = apply_scenario(config, scenario, explicit=explicit)
    config = replace(config, **{k: v for k, v in knobs.items() if v is not None})
    config.validate()
    check_output(out)
    with Progress(
        TextColumn("simulating"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("frames"),
        TimeRemainingColumn(),
        transient=False,
    ) as bar:
        task = bar.add_task("simulate", total=None)

        def report(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total)

        path = simulate_survey(out, config, progress=report)
    typer.echo(f"wrote {path} ({config.pairs} sonar frames, scenario {scenario}, seed {config.seed})")
