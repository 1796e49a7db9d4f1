"""`knots convert`: native sonar logs (and optical video) to a survey bundle's frame folders."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer

from app.cli.base import cli, friendly_errors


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
