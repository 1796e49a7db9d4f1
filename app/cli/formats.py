"""`knots convert`: native sonar logs (and optical video) to a survey bundle's frame folders."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer

from app.cli.base import cli, friendly_errors
from app.core.errors import InputError


@cli.command("convert")
@friendly_errors
def convert(
    log: Path = typer.Argument(
        ..., help="Sonar log (.glf, .dat, .aris, .oculus, ROS .bag or bag folder) or a video"
    ),
    out: Path = typer.Option(..., "--out", help="Bundle folder to write sonar/ (and optical/) into"),
    timezone: str | None = typer.Option(
        None, help="IANA time zone of the PC that logged a Gemini .glf (its times are local); default UTC"
    ),
    topic: str | None = typer.Option(None, help="Sonar topic of a ROS bag (needed when it has several)"),
    camera_topic: str | None = typer.Option(None, help="Camera topic of a ROS bag to write into optical/"),
    video: Path | None = typer.Option(None, help="Optical video to write into optical/"),
    video_start: float | None = typer.Option(None, help="UTC time (s) of the video's first frame"),
    fps: float | None = typer.Option(None, help="Video frame rate (default: the rate the file states)"),
    video_timestamps: Path | None = typer.Option(None, help="CSV with one UTC timestamp per video frame"),
    fmt: str | None = typer.Option(None, "--format", help="Force a reader: glf, aris, oculus, rosbag"),
    force: bool = typer.Option(False, help="Replace frames already converted in OUT"),
    json_out: bool = typer.Option(False, "--json", help="Print the sensor metadata as JSON"),
) -> None:
    """Convert a native recording into PNG frames + sonar/frames.csv + sonar.json (+ sensor.json)."""
    from rich.console import Console
    from rich.progress import Progress, SpinnerColumn, TextColumn

    from app.core.errors import InputError
    from app.core.formats.convert import (
        _write_json,
        convert_bag_camera,
        convert_sonar_logs,
        convert_video,
    )
    from app.core.formats.video import VIDEO_SUFFIXES, read_timestamps_csv

    if not log.exists():
        raise InputError("not found", file=str(log))
    if log.is_file() and log.suffix.lower() in VIDEO_SUFFIXES and video is None:
        log, video = None, log  # type: ignore[assignment]
    out.mkdir(parents=True, exist_ok=True)
    targets = []
    if log is not None:
        targets.append(out / "sonar")
    if video is not None or camera_topic is not None:
        targets.append(out / "optical")
    for folder in targets:
        if (folder / "frames.csv").exists():
            if not force:
                raise InputError(
                    "already holds converted frames; use --force to replace them",
                    file=str(folder / "frames.csv"),
                )
            from app.core.formats.convert import remove_converted_frames

            remove_converted_frames(folder)
    sensor: dict[str, Any] = {}
    console = Console(stderr=True)
    with Progress(
        SpinnerColumn(),
        TextColumn("{task.description}"),
        TextColumn("{task.completed} frames"),
        console=console,
        transient=True,
    ) as bar:
        task = bar.add_task("reading", total=None)

        def progress(stage: str, done: int, total: int | None) -> None:
            bar.update(task, description=stage, completed=done, total=total)

        if log is not None:
            spec, sensor["sonar"] = convert_sonar_logs(
                [log], out / "sonar", timezone=timezone, topic=topic, format=fmt, progress=progress
            )
            sonar_json = out / "sonar.json"
            if sonar_json.is_file():
                try:
                    old = json.loads(sonar_json.read_text(encoding="utf-8"))
                    if isinstance(old, dict) and "yaw_offset_deg" in old:
                        spec["yaw_offset_deg"] = old["yaw_offset_deg"]
                except json.JSONDecodeError:
                    pass
            _write_json(sonar_json, spec)
        if video is not None:
            stamps = read_timestamps_csv(video_timestamps) if video_timestamps is not None else None
            if stamps is None and video_start is None:
                raise InputError(
                    "give --video-start (UTC seconds of the first frame) or --video-timestamps",
                    field="video_start",
                )
            sensor["optical"] = convert_video(
                video,
                out / "optical",
                timestamps=stamps,
                start_time_s=video_start,
                fps=fps,
                timestamps_name=str(video_timestamps or ""),
                progress=progress,
            )
        elif camera_topic is not None and log is not None:
            sensor["optical"] = convert_bag_camera(
                log, out / "optical", topic=camera_topic, progress=progress
            )
    path = out / "sensor.json"
    merged: dict[str, Any] = {}
    if path.is_file():
        try:
            merged = json.loads(path.read_text(encoding="utf-8"))
        except json.JSONDecodeError:
            merged = {}
    merged.update(sensor)
    _write_json(path, merged)
    for part in sensor.values():
        for warning in part.get("warnings", []):
            console.print(f"[yellow]warning:[/yellow] {warning}")
    if json_out:
        typer.echo(json.dumps(sensor, indent=2))
    else:
        for kind, part in sensor.items():
            typer.echo(f"{kind}: {part['n_frames']} frames -> {out / kind}")
        if not (out / "camera.json").exists() or not (out / "survey.json").exists():
            typer.echo("note: the bundle also needs survey.json and camera.json (see docs/bundle-format.md)")


def _pair(text: str | None, option: str, sep: str) -> list[float] | None:
    if text is None:
        return None
    parts = text.split(sep)
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != 2:
        raise InputError(
            f"{option} {text!r}: expected two numbers separated by '{sep}'", field=option.lstrip("-")
        )
    return values


def _m_per_px(text: str | None) -> float | list[float] | None:
    if text is None:
        return None
    if "," in text:
        return _pair(text, "--m-per-px", ",")
    try:
        return float(text)
    except ValueError:
        raise InputError(f"--m-per-px {text!r}: expected a number or X,Y", field="m_per_px") from None


@cli.command("convert-fan")
@friendly_errors
def convert_fan(
    images: Path = typer.Argument(..., help="Folder of fan (cartesian) sonar images"),
    out: Path = typer.Option(..., "--out", help="New bundle folder to write (sonar-only)"),
    boxes: Path | None = typer.Option(
        None,
        help="Boxes in fan pixels: a folder of VOC .xml or YOLO .txt files (one per image), or a COCO .json",
    ),
    box_format: str | None = typer.Option(
        None, "--box-format", help="voc, coco or yolo (default: from --boxes)"
    ),
    masks: Path | None = typer.Option(
        None, help="Folder of per-pixel class masks (same names as the images)"
    ),
    classes: str | None = typer.Option(
        None, help="Class names, comma-separated, in mask-value order (value 1 first; 0 is background)"
    ),
    ignore_class: list[str] | None = typer.Option(
        None, "--ignore-class", help="A class to leave out, e.g. a tank wall (repeatable)"
    ),
    geometry: Path | None = typer.Option(
        None, "--geometry", help="JSON file with the fan geometry (options below override it)"
    ),
    apex: str | None = typer.Option(None, help="Sonar position in the image, X,Y in fan pixels"),
    bearings: str | None = typer.Option(None, help="Bearings of the outer beam centres, MIN:MAX in degrees"),
    beams: int | None = typer.Option(None, help="Number of beams (polar columns)"),
    spacing: str | None = typer.Option(None, help="Beam spacing: uniform (default) or sine"),
    near_px: float | None = typer.Option(
        None, "--near-px", help="Range of the first polar row, fan px from the apex"
    ),
    far_px: float | None = typer.Option(
        None, "--far-px", help="Range of the last polar row, fan px from the apex"
    ),
    m_per_px: str | None = typer.Option(
        None, "--m-per-px", help="Metres per fan pixel, or X,Y when the export stretched the fan"
    ),
    range_rows: int | None = typer.Option(
        None, "--range-rows", help="Rows of the polar frame (default: one per fan pixel of range)"
    ),
    frames: str | None = typer.Option(
        None, help="Frame numbers to convert (the last number in each file name), e.g. 0-1199 or 0-99,200-299"
    ),
    fps: float = typer.Option(1.0, help="Frame rate for the timestamps (frame number / fps)"),
    name: str | None = typer.Option(None, help="Survey name (default: the folder above the images)"),
    skip_other_fans: bool = typer.Option(
        False, help="Leave out frames drawn with another fan (another set-up) than the geometry's"
    ),
    force: bool = typer.Option(False, help="Replace OUT if an earlier fan-image conversion wrote it"),
    json_out: bool = typer.Option(False, "--json", help="Print the conversion summary as JSON"),
) -> None:
    """Convert a folder of fan images (+ boxes, masks) into a sonar-only bundle of polar frames."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from app.core.formats.fanimages import FanDataset, class_list, convert_fan_images, fan_geometry

    bearing_range = _pair(bearings, "--bearings", ":")
    fan = fan_geometry(
        {
            "apex_px": _pair(apex, "--apex", ","),
            "bearing_min_deg": bearing_range[0] if bearing_range else None,
            "bearing_max_deg": bearing_range[1] if bearing_range else None,
            "n_beams": beams,
            "spacing": spacing,
            "near_px": near_px,
            "far_px": far_px,
            "m_per_px": _m_per_px(m_per_px),
            "n_ranges": range_rows,
        },
        geometry_file=geometry,
    )
    names = class_list(classes)
    if not names:
        raise InputError("give --classes NAME,NAME,... (in mask-value order, value 1 first)", field="classes")
    dataset = FanDataset(
        images,
        fan,
        names,
        boxes=boxes,
        box_format=box_format,
        masks_dir=masks,
        ignore=list(ignore_class or []),
        frames=frames,
        fps=fps,
        name=name,
        skip_other_fans=skip_other_fans,
    )
    console = Console(stderr=True)
    with Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), console=console, transient=True
    ) as bar:
        task = bar.add_task("fan images", total=None, visible=not json_out)

        def progress(stage: str, done: int, total: int | None) -> None:
            bar.update(task, description=stage, completed=done, total=total)

        sensor = convert_fan_images(dataset, out, force=force, progress=progress)
    for warning in sensor["warnings"]:
        console.print(f"[yellow]warning:[/yellow] {warning}")
    if json_out:
        typer.echo(json.dumps(sensor, indent=2))
        return
    truth = sensor["truth_boxes"]
    typer.echo(
        f"sonar: {sensor['n_frames']} frames (numbers {sensor['first_frame']}-{sensor['last_frame']}), "
        f"{sensor['n_beams']} beams x {sensor['n_ranges']} ranges, {sensor['range_min_m']:.2f}-"
        f"{sensor['range_max_m']:.2f} m -> {out / 'sonar'}"
    )
    typer.echo(
        f"truth: {truth['from_mask'] + truth['from_mask_pixels']} boxes from masks, {truth['from_box']} "
        f"covering fan boxes, {truth['ignored']} left out -> {out / 'truth' / 'sonar'}"
    )
    if sensor["other_fans_skipped"] and sensor["other_fan_frames"]:
        typer.echo(f"skipped {len(sensor['other_fan_frames'])} frames drawn with another fan")
