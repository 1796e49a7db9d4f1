"""Engine commands: transfer, autolabel, evaluate, calibrate, bench."""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Annotated, Any

import typer

from app.cli.base import cli, friendly_errors
from app.core.errors import InputError

PresetOption = Annotated[str, typer.Option("--preset", help="Parameter preset: paper or default.")]
ParamOption = Annotated[
    list[str] | None,
    typer.Option("--param", help="Override one parameter, NAME=VALUE (repeatable; see docs/engine.md)."),
]


def _params(preset_name: str, overrides: list[str] | None) -> Any:
    from app.core.params import preset

    parsed: dict[str, str] = {}
    for item in overrides or []:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise InputError(f"--param {item!r}: expected NAME=VALUE", field="param")
        parsed[name.strip()] = value
    return preset(preset_name).with_overrides(parsed)


def _progress() -> Any:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        transient=True,
    )


def _parse_azimuth(text: str) -> tuple[str, float, float]:
    parts = text.rsplit(":", 2)
    if len(parts) != 3:
        raise InputError(f"--azimuth {text!r}: expected CLASS:DEG0:DEG1, e.g. pot:-5:3", field="azimuth")
    label, deg0, deg1 = parts
    try:
        return label, float(deg0), float(deg1)
    except ValueError:
        raise InputError(f"--azimuth {text!r}: DEG0 and DEG1 must be numbers", field="azimuth") from None


def _read_optical_boxes(path: Path, camera: Any, classes: list[str]) -> list[Any]:
    """Optical boxes from a YOLO label file (raw frame) or a JSON list of {class, x0, y0, x1, y1}."""
    from app.core.boxes import Box, read_yolo
    from app.core.geometry import read_json

    if not path.is_file():
        raise InputError("file not found", file=str(path))
    if path.suffix.lower() != ".json":
        return read_yolo(path, camera.width, camera.height, classes, name=path.name)
    data = read_json(path)
    items = data.get("boxes") if isinstance(data, dict) else data
    if not isinstance(items, list):
        raise InputError('expected a list of {"class", "x0", "y0", "x1", "y1"}', file=path.name)
    boxes = []
    for index, item in enumerate(items):
        where = f"boxes[{index}]"
        if not isinstance(item, dict):
            raise InputError("expected an object", file=path.name, field=where)
        label = item.get("class", item.get("label"))
        if not isinstance(label, str) or not label:
            raise InputError("missing 'class'", file=path.name, field=f"{where}.class")
        values = []
        for key in ("x0", "y0", "x1", "y1"):
            value = item.get(key)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise InputError(
                    f"'{key}' must be a number, got {value!r}", file=path.name, field=f"{where}.{key}"
                )
            values.append(float(value))
        score = item.get("score")
        boxes.append(
            Box(
                values[0],
                values[1],
                values[2],
                values[3],
                label,
                float(score) if isinstance(score, int | float) else None,
            )
        )
    return boxes


@cli.command("transfer")
@friendly_errors
def transfer_command(
    sonar_image: Annotated[Path, typer.Argument(help="Polar sonar frame (8-bit greyscale PNG).")],
    sonar_json: Annotated[Path, typer.Option("--sonar-json", help="sonar.json of the frame.")],
    azimuth: Annotated[
        list[str] | None,
        typer.Option("--azimuth", help="CLASS:DEG0:DEG1 camera azimuth interval (repeatable)."),
    ] = None,
    optical_boxes: Annotated[
        Path | None,
        typer.Option("--optical-boxes", help="YOLO label file of the raw optical frame, or JSON."),
    ] = None,
    camera_json: Annotated[
        Path | None, typer.Option("--camera-json", help="camera.json (with --optical-boxes).")
    ] = None,
    classes: Annotated[
        str, typer.Option("--classes", help="Class names of YOLO ids, in order.")
    ] = "person,pot,pan",
    preset_name: PresetOption = "default",
    param: ParamOption = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """Find the sonar boxes for optical boxes (or azimuth intervals) in one frame."""
    import cv2
    import numpy as np

    from app.core.geometry import SonarSpec
    from app.core.optics import CameraModel
    from app.core.preprocess import check_sonar_image
    from app.core.transfer import transfer, transfer_azimuths

    params = _params(preset_name, param)
    spec = SonarSpec.load(sonar_json)
    if not sonar_image.is_file():
        raise InputError("file not found", file=str(sonar_image))
    data = np.fromfile(str(sonar_image), dtype=np.uint8)
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if image is None:
        raise InputError("cannot decode the image", file=sonar_image.name)
    if image.ndim == 3:
        raise InputError(
            f"has {image.shape[2]} channels; a polar sonar frame must be 8-bit greyscale",
            file=sonar_image.name,
        )
    geometry = spec.geometry(image.shape[0])
    check_sonar_image(image, geometry, name=sonar_image.name)
    if bool(azimuth) == (optical_boxes is not None):
        raise InputError(
            "give either --azimuth CLASS:DEG0:DEG1 or --optical-boxes F with --camera-json F", field="azimuth"
        )
    if azimuth:
        result = transfer_azimuths(image, geometry, [_parse_azimuth(a) for a in azimuth], params)
    else:
        if camera_json is None:
            raise InputError("--optical-boxes needs --camera-json", field="camera-json")
        assert optical_boxes is not None
        camera = CameraModel.load(camera_json)
        boxes = _read_optical_boxes(
            optical_boxes, camera, [c.strip() for c in classes.split(",") if c.strip()]
        )
        result = transfer(image, geometry, boxes, camera, params)
    out = result.as_dict()
    if as_json:
        typer.echo(json.dumps({"boxes": out["boxes"], "misses": out["misses"]}, indent=2))
        return
    for det in result.boxes:
        b = det.box
        typer.echo(
            f"{b.label}: x {b.x0:.0f}-{b.x1:.0f}, y {b.y0:.0f}-{b.y1:.0f}  range {det.range_m[0]:.2f}-"
            f"{det.range_m[1]:.2f} m, bearing {det.bearing_deg[0]:.1f}..{det.bearing_deg[1]:.1f} deg"
        )
    for miss in result.misses:
        typer.echo(f"{miss.label}: no box ({miss.reason})")


def _workers(value: int) -> int:
    return value if value > 0 else (os.cpu_count() or 1)


@cli.command("autolabel")
@friendly_errors
def autolabel_command(
    bundle_path: Annotated[Path, typer.Argument(metavar="BUNDLE", help="Survey bundle folder or .zip.")],
    out: Annotated[Path, typer.Option("--out", help="Folder for <sonar stem>.txt YOLO label files.")],
    preset_name: PresetOption = "default",
    param: ParamOption = None,
    max_gap_s: Annotated[float, typer.Option("--max-gap-s", help="Pairing limit in seconds.")] = 0.05,
    workers: Annotated[int, typer.Option("--workers", help="Processes (0 = one per core).")] = 0,
    save_conf: Annotated[
        bool,
        typer.Option(
            "--save-conf",
            help="End each line with the box's transfer confidence (Ultralytics' save_conf layout), "
            "not the optical box's score; such files are predictions, not training labels.",
        ),
    ] = False,
) -> None:
    """Write the automatic sonar boxes of every paired frame as YOLO labels."""
    from dataclasses import replace

    from app.core.boxes import to_yolo_line
    from app.core.bundle import load_bundle
    from app.core.transfer import label_bundle

    params = _params(preset_name, param)
    bundle = load_bundle(bundle_path, check_images=False)
    _note_missing_sizes(bundle, params)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    n_boxes = n_misses = n_frames = 0
    rows, cols = bundle.sonar_shape
    try:
        with _progress() as progress:
            task = progress.add_task("auto-labelling", total=len(bundle.sonar_frames))
            for result in label_bundle(bundle, params, max_gap_s=max_gap_s, workers=_workers(workers)):
                progress.advance(task)
                if result.optical_index < 0:
                    continue
                rec = bundle.sonar_frames[result.sonar_index]
                boxes = [replace(d.box, score=d.confidence) if save_conf else d.box for d in result.boxes]
                lines = [to_yolo_line(b, cols, rows, bundle.classes) for b in boxes]
                (staging / f"{rec.stem}.txt").write_text("".join(line + "\n" for line in lines))
                n_frames += 1
                n_boxes += len(result.boxes)
                n_misses += len(result.misses)
        if out.exists():
            for item in staging.iterdir():
                os.replace(item, out / item.name)
            shutil.rmtree(staging)
        else:
            os.replace(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    typer.echo(
        f"wrote {n_frames} label files to {out}: {n_boxes} boxes, {n_misses} optical boxes without a "
        "sonar box"
    )


def given_bands(
    truth: list[Any], geometry: Any, jitter_deg: float, rng: Any
) -> list[tuple[str, float, float]]:
    """Per truth box, its bearing extent as the optical band (class, deg0, deg1), in camera azimuth.

    With ``jitter_deg`` each edge moves by N(0, jitter_deg) degrees, as a detector and a calibration
    would move it; edges that cross are swapped, and the band is kept inside the sonar's sector.
    """
    lo_edge = float(geometry.bearing_deg_at(0.0))
    hi_edge = float(geometry.bearing_deg_at(float(geometry.n_beams)))
    bands = []
    for box in truth:
        deg0, deg1 = float(geometry.bearing_deg_at(box.x0)), float(geometry.bearing_deg_at(box.x1))
        if jitter_deg > 0:
            deg0, deg1 = sorted((deg0 + rng.normal(0.0, jitter_deg), deg1 + rng.normal(0.0, jitter_deg)))
        deg0 = min(max(deg0, lo_edge), hi_edge - 1e-3)
        deg1 = min(max(deg1, deg0 + 1e-3), hi_edge)
        # transfer_azimuths takes camera azimuths: sonar bearing + yaw_offset_deg.
        bands.append((box.label, deg0 + geometry.yaw_offset_deg, deg1 + geometry.yaw_offset_deg))
    return bands


def transfer_given_bands(
    image: Any, geometry: Any, bands: list[tuple[str, float, float]], params: Any
) -> Any:
    """The engine call of ``--bands truth``: the one place evaluation runs it on given bands."""
    from app.core.transfer import transfer_azimuths

    return transfer_azimuths(image, geometry, bands, params)


def _given_band_frame(
    bundle: Any, params: Any, index: int, jitter_deg: float, seed: int
) -> tuple[list[Any], list[Any], list[str]]:
    """One frame with truth bands: (automatic boxes, truth boxes, reasons of the bands without a box)."""
    import numpy as np

    geometry = bundle.geometry()
    rec = bundle.sonar_frames[index]
    truth = bundle.truth_sonar_boxes(rec) or []
    # One generator per frame: the same seed gives the same bands whatever frames are chosen.
    bands = given_bands(truth, geometry, jitter_deg, np.random.default_rng([seed, index]))
    if not bands:
        return [], truth, []
    result = transfer_given_bands(bundle.read_sonar(rec), geometry, bands, params)
    return [d.box for d in result.boxes], truth, [m.reason for m in result.misses]


_GIVEN: dict[str, Any] = {}


def _given_worker_init(root: str, params: Any, jitter_deg: float, seed: int) -> None:
    import cv2

    from app.core.bundle import load_bundle

    cv2.setNumThreads(1)  # one process per core
    _GIVEN.update(
        bundle=load_bundle(Path(root), check_images=False), params=params, jitter=jitter_deg, seed=seed
    )


def _given_worker_run(index: int) -> tuple[list[Any], list[Any], list[str]]:
    return _given_band_frame(_GIVEN["bundle"], _GIVEN["params"], index, _GIVEN["jitter"], _GIVEN["seed"])


def _given_band_frames(
    bundle: Any, params: Any, indices: list[int], jitter_deg: float, seed: int, workers: int, advance: Any
) -> tuple[list[tuple[list[Any], list[Any]]], dict[str, int]]:
    """Every frame with truth bands, in frame order, over ``workers`` processes."""
    import multiprocessing

    frames: list[tuple[list[Any], list[Any]]] = []
    misses: dict[str, int] = {}

    def keep(found: tuple[list[Any], list[Any], list[str]]) -> None:
        frames.append((found[0], found[1]))
        for reason in found[2]:
            misses[reason] = misses.get(reason, 0) + 1
        advance()

    if workers <= 1 or len(indices) < 2 * workers:
        for index in indices:
            keep(_given_band_frame(bundle, params, index, jitter_deg, seed))
        return frames, misses
    context = multiprocessing.get_context("spawn" if sys.platform == "darwin" else "forkserver")
    init = (str(bundle.root), params, jitter_deg, seed)
    with context.Pool(workers, initializer=_given_worker_init, initargs=init) as pool:
        for found in pool.imap(_given_worker_run, indices, chunksize=8):
            keep(found)
    return frames, misses


def _note_missing_sizes(bundle: Any, params: Any) -> None:
    """Say on stderr which classes have no size in survey.json (their range prior is off)."""
    from app.core.bundle import load_bundle
    from app.core.transfer import classes_without_size

    if params.cluster_choice != "range_prior":
        return
    if not hasattr(bundle, "classes"):
        try:
            bundle = load_bundle(bundle, check_images=False)
        except InputError:
            return  # evaluate reports the bundle's problems itself
    missing = classes_without_size(bundle, params)
    if missing:
        typer.echo(
            f'note: no size for {", ".join(missing)} (survey.json "class_sizes_m", e.g. '
            f'{{"{missing[0]}": 0.5}} in metres): those boxes get no range prior',
            err=True,
        )


def evaluate_bundle(
    bundle_path: Path,
    against: str,
    params: Any,
    *,
    max_gap_s: float = 0.05,
    workers: int = 1,
    progress: bool = True,
    bands: str = "optical",
    band_jitter_deg: float = 0.0,
    seed: int = 0,
) -> dict[str, Any]:
    """Transfer over a bundle and compare with truth or manual boxes: the paper's Table I.

    ``bands="optical"`` transfers the bundle's optical boxes; ``bands="truth"`` gives the engine
    each truth box's bearing extent as its band (moved by N(0, band_jitter_deg) per edge, seeded),
    which evaluates the range stage alone and needs no optical side.
    """
    import math

    from app.core.boxes import iou
    from app.core.bundle import load_bundle
    from app.core.metrics import iou_table
    from app.core.transfer import in_camera_view, label_bundle

    if against not in ("truth", "manual"):
        raise InputError(f"--against must be 'truth' or 'manual', got {against!r}", field="against")
    if bands not in ("optical", "truth"):
        raise InputError(f"--bands must be 'optical' or 'truth', got {bands!r}", field="bands")
    if bands == "truth" and against != "truth":
        raise InputError(
            "--bands truth takes its bands from the truth boxes: use it with --against truth", field="bands"
        )
    if not (math.isfinite(band_jitter_deg) and band_jitter_deg >= 0):
        raise InputError(
            f"--band-jitter-deg must be >= 0 degrees, got {band_jitter_deg}", field="band_jitter_deg"
        )
    if band_jitter_deg > 0 and bands != "truth":
        raise InputError(
            "--band-jitter-deg moves given bands: use it with --bands truth", field="band_jitter_deg"
        )
    bundle = load_bundle(bundle_path, check_images=False)
    reference = bundle.truth_sonar_boxes if against == "truth" else bundle.manual_sonar_boxes
    indices = [i for i, rec in enumerate(bundle.sonar_frames) if reference(rec) is not None]
    if not indices:
        folder = "truth/sonar" if against == "truth" else "labels/sonar"
        raise InputError(f"the bundle has no reference boxes under {folder}/", file=folder)
    if bands == "truth":
        if progress:
            with _progress() as bar:
                task = bar.add_task("evaluating with truth bands", total=len(indices))
                given, given_misses = _given_band_frames(
                    bundle, params, indices, band_jitter_deg, seed, workers, lambda: bar.advance(task)
                )
        else:
            given, given_misses = _given_band_frames(
                bundle, params, indices, band_jitter_deg, seed, workers, lambda: None
            )
        return {
            "table": dict(iou_table(given, bundle.classes)),
            "frames": len(given),
            "transfer_misses": given_misses,
            "split_view": False,
        }
    if bundle.sonar_only:
        raise InputError(
            "the bundle is sonar-only (no optical frames to transfer); evaluate it with --bands truth",
            field="bands",
        )
    # Against simulator truth, objects the paired optical frame does not show (outside the camera's
    # view, past its visibility, or no optical frame within max_gap_s) are counted apart: the
    # paper's manual labels were drawn looking at the optical frames (docs/engine.md).
    split_view = against == "truth" and (bundle.root / "truth" / "optical").is_dir()
    geometry = bundle.geometry()
    frames = []
    frames_all = []
    frames_detected: list[tuple[list[Any], list[Any]]] = []
    not_in_optical = dict.fromkeys(bundle.classes, 0)
    misses: dict[str, int] = {}
    with _progress() as bar:
        task = bar.add_task(f"evaluating against {against}", total=len(indices), visible=progress)
        for result in label_bundle(bundle, params, max_gap_s=max_gap_s, workers=workers, indices=indices):
            bar.advance(task)
            ref = reference(bundle.sonar_frames[result.sonar_index]) or []
            autos = [d.box for d in result.boxes]
            for miss in result.misses:
                misses[miss.reason] = misses.get(miss.reason, 0) + 1
            frames_all.append((autos, ref))
            if not split_view:
                frames.append((autos, ref))
                continue
            optical_truth = (
                bundle.truth_optical_boxes(bundle.optical_frames[result.optical_index]) or []
                if result.optical_index >= 0
                else []
            )
            seen = in_camera_view(ref, optical_truth, bundle.camera, geometry)
            shown = [r for r, s in zip(ref, seen, strict=True) if s]
            hidden = [r for r, s in zip(ref, seen, strict=True) if not s]
            for r in hidden:
                not_in_optical[r.label] = not_in_optical.get(r.label, 0) + 1
            # An automatic box on an object the camera cannot show is neither a hit nor a false positive.
            kept = [
                a
                for a in autos
                if not any(r.label == a.label and iou(a.xyxy, r.xyxy) > 0 for r in hidden)
                or any(r.label == a.label and iou(a.xyxy, r.xyxy) > 0 for r in shown)
            ]
            frames.append((kept, shown))
            # The transfer's own share: objects the optical detections (the transfer's input) cover.
            # An object the detector missed cannot get a box whatever the transfer does; the paper's
            # Table I counts automatic boxes, each made from a detection.
            detections = (
                bundle.optical_boxes(bundle.optical_frames[result.optical_index]) or []
                if result.optical_index >= 0
                else []
            )
            found = in_camera_view(shown, detections, bundle.camera, geometry)
            frames_detected.append((kept, [r for r, f in zip(shown, found, strict=True) if f]))
    table: dict[str, dict[str, Any]] = dict(iou_table(frames, bundle.classes))
    if split_view:
        everything = iou_table(frames_all, bundle.classes)
        detected = iou_table(frames_detected, bundle.classes)
        for name, row in table.items():
            full = everything[name]
            row["not_in_optical"] = (
                sum(not_in_optical.values()) if name == "all" else not_in_optical.get(name, 0)
            )
            row["all_truth"] = {k: full[k] for k in ("n", "n_overlap", "mean_iou", "mean_iou_se")}
            row["given_detection"] = {
                k: detected[name][k] for k in ("n", "n_overlap", "n_iou_gt_05", "mean_iou", "mean_iou_se")
            }
            row["not_detected"] = row["n"] - detected[name]["n"]
    return {"table": table, "frames": len(frames), "transfer_misses": misses, "split_view": split_view}


@cli.command("evaluate")
@friendly_errors
def evaluate_command(
    bundle_path: Annotated[Path, typer.Argument(metavar="BUNDLE", help="Survey bundle folder or .zip.")],
    against: Annotated[
        str, typer.Option("--against", help="truth (simulator) or manual (labels/sonar).")
    ] = "truth",
    preset_name: PresetOption = "default",
    param: ParamOption = None,
    max_gap_s: Annotated[float, typer.Option("--max-gap-s", help="Pairing limit in seconds.")] = 0.05,
    workers: Annotated[int, typer.Option("--workers", help="Processes (0 = one per core).")] = 0,
    bands: Annotated[
        str,
        typer.Option(
            "--bands",
            help="optical: transfer the optical boxes; truth: each truth box's bearing extent is the band.",
        ),
    ] = "optical",
    band_jitter_deg: Annotated[
        float,
        typer.Option("--band-jitter-deg", help="With --bands truth: move each band edge by N(0, D) degrees."),
    ] = 0.0,
    seed: Annotated[int, typer.Option("--seed", help="Seed of --band-jitter-deg.")] = 0,
    as_json: Annotated[bool, typer.Option("--json", help="Print the table as JSON.")] = False,
) -> None:
    """Run the transfer on a bundle and print the paper's Table I against truth or manual boxes."""
    params = _params(preset_name, param)
    _note_missing_sizes(bundle_path, params)
    report = evaluate_bundle(
        bundle_path,
        against,
        params,
        max_gap_s=max_gap_s,
        workers=_workers(workers),
        progress=not as_json,
        bands=bands,
        band_jitter_deg=band_jitter_deg,
        seed=seed,
    )
    table = report["table"]
    if as_json:
        typer.echo(json.dumps(table, indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    scope = ", objects the paired optical frame shows" if report["split_view"] else ""
    if bands == "truth":
        scope = ", bands from the truth boxes" + (
            f" moved by N(0, {band_jitter_deg:g} deg), seed {seed}" if band_jitter_deg > 0 else ""
        )
    view = Table(title=f"IOU against {against} ({preset_name} preset, {report['frames']} frames{scope})")
    for column in (
        "class",
        "n",
        "overlap",
        "IOU>0.5",
        "mean IOU",
        "mean IOU (overlapping)",
        "misses",
        "false pos.",
        *(
            ("not in optical", "all truth: n, mean IOU", "detected: n, mean IOU")
            if report["split_view"]
            else ()
        ),
    ):
        view.add_column(column, justify="left" if column == "class" else "right")
    for name, row in table.items():
        view.add_row(
            name,
            str(row["n"]),
            str(row["n_overlap"]),
            str(row["n_iou_gt_05"]),
            f"{row['mean_iou']:.3f} ± {row['mean_iou_se']:.4f}",
            f"{row['mean_iou_overlap']:.3f} ± {row['mean_iou_overlap_se']:.4f}",
            str(row["misses"]),
            str(row["false_positives"]),
            *(
                (
                    str(row["not_in_optical"]),
                    f"{row['all_truth']['n']}, {row['all_truth']['mean_iou']:.3f}",
                    f"{row['given_detection']['n']}, {row['given_detection']['mean_iou']:.3f}",
                )
                if report["split_view"]
                else ()
            ),
        )
    # Piped or captured: no terminal width to fit, so do not squeeze the table into 80 columns.
    Console(width=None if sys.stdout.isatty() else 200).print(view)
    if report["transfer_misses"]:
        for reason, count in sorted(report["transfer_misses"].items(), key=lambda kv: -kv[1]):
            source = "truth bands" if bands == "truth" else "optical boxes"
            typer.echo(f"  {count} {source} without a sonar box: {reason}")


@cli.command("calibrate")
@friendly_errors
def calibrate_command(
    bundle_path: Annotated[
        Path, typer.Argument(metavar="BUNDLE", help="Bundle with calibration/ and board.json.")
    ],
    out: Annotated[Path | None, typer.Option("--out", help="Write the calibrated camera.json here.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """Calibrate the camera from the bundle's checkerboard images and report the RMS reprojection error."""
    from app.core.bundle import load_bundle
    from app.core.calibration import calibrate_folder, write_camera_json

    bundle = load_bundle(bundle_path, check_images=False)
    if bundle.board is None or not bundle.calibration_images:
        raise InputError(
            "the bundle has no calibration images with calibration/board.json", file="calibration/"
        )
    with _progress() as bar:
        task = bar.add_task(
            "finding the checkerboard", total=len(bundle.calibration_images), visible=not as_json
        )
        result = calibrate_folder(
            bundle.root / "calibration",
            bundle.board,
            bundle.calibration_images,
            progress=lambda done, total: bar.update(task, completed=done),
        )
    if out is not None:
        write_camera_json(result.camera, out)
    if as_json:
        typer.echo(json.dumps(result.as_dict(), indent=2))
        return
    cam = result.camera
    typer.echo(
        f"RMS reprojection error {result.rms_px:.3f} px over {result.n_views} views "
        f"({len(result.rejected)} images without a board)"
    )
    typer.echo(
        f"fx {cam.fx:.2f} fy {cam.fy:.2f} cx {cam.cx:.2f} cy {cam.cy:.2f} dist "
        + ", ".join(f"{d:.4f}" for d in cam.dist)
    )
    if out is not None:
        typer.echo(f"wrote {out}")


@cli.command("bench")
@friendly_errors
def bench_command(
    preset_name: PresetOption = "default",
    param: ParamOption = None,
    pairs: Annotated[int, typer.Option("--pairs", help="Pairs timed per process.")] = 200,
    workers: Annotated[
        int, typer.Option("--workers", help="Processes for the all-core run (0 = one per core).")
    ] = 0,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
    contrib_path: Annotated[
        Path | None,
        typer.Option(
            "--contrib-path",
            help="Folder holding OpenCV contrib (pip install --target DIR opencv-contrib-python-headless): "
            "its anisotropicDiffusion, 10 iterations on one thread, is timed on the same frame for the "
            "ratio. Default: $KNOTS_CONTRIB_PATH.",
        ),
    ] = None,
) -> None:
    """Time preprocessing + transfer of two optical boxes on a 512-beam x 1500-range frame."""
    from app.core.bench import run_bench

    if pairs < 1:
        raise InputError("--pairs must be at least 1", field="pairs")
    report = run_bench(
        _params(preset_name, param), pairs=pairs, workers=_workers(workers), contrib_path=contrib_path
    )
    if as_json:
        typer.echo(json.dumps(report, indent=2))
        return
    typer.echo(
        f"{report['ms_per_pair']:.2f} ms per pair (median, one core): {report['pairs_per_s']:.1f} pairs/s; "
        f"{report['pairs_per_s_all_cores']:.1f} pairs/s on {report['workers']} processes "
        f"({report['speedup_all_cores']:.2f}x)"
    )
    typer.echo("stages (median ms): " + ", ".join(f"{k} {v:.2f}" for k, v in report["stages_ms"].items()))
    reference = report["anisotropic_diffusion_10"]
    if "ratio" in reference:
        typer.echo(
            "OpenCV contrib anisotropicDiffusion (10 iterations, one thread, same frame): "
            f"{reference['ms']:.2f} ms; ratio {reference['ratio']:.3f} (target <= 0.12)"
        )
    else:
        typer.echo(f"OpenCV contrib anisotropicDiffusion: {reference['error']}")
