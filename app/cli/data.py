"""Data commands: export, import, train, predict (on survey bundles; heavy imports inside commands)."""

from __future__ import annotations

import contextlib
import json
import os
import sys
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import typer

from app.cli.base import cli, friendly_errors
from app.core.boxes import Box, write_yolo
from app.core.errors import InputError


class Format(StrEnum):
    yolo = "yolo"
    labelstudio = "labelstudio"
    coco = "coco"


class BoxSource(StrEnum):
    auto = "auto"
    manual = "manual"
    truth = "truth"
    manual_else_auto = "manual-else-auto"


class View(StrEnum):
    polar = "polar"
    fan = "fan"


@contextmanager
def _progress(label: str, enabled: bool = True) -> Iterator[Callable[[int, int], None]]:
    """A rich progress bar on stderr, as a ``progress(done, total)`` callback."""
    if not enabled:
        yield lambda done, total: None
        return
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    with Progress(
        TextColumn(label),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        transient=True,
    ) as bar:
        task = bar.add_task(label, total=None)

        def update(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total)

        yield update


def _parse_split(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"--split takes fractions like 0.75,0.25, got {text!r}", field="split") from None
    if len(values) not in (2, 3):
        raise InputError("--split takes two (train,val) or three (train,val,test) fractions", field="split")
    return values


def bundle_items(
    bundle_path: Path,
    source: BoxSource,
    *,
    preset: str = "default",
    workers: int = 1,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[Any, list[Any]]:
    """Load a bundle and build one ExportItem per sonar frame with the chosen boxes.

    ``manual`` and ``truth`` keep only frames that have such a label file; ``auto`` runs the
    transfer with ``preset`` over every paired frame; ``manual-else-auto`` takes the manual
    boxes where a frame has them and the automatic ones elsewhere.
    """
    from app.core.bundle import load_bundle
    from app.core.exchange import ExportItem

    bundle = load_bundle(bundle_path)
    geometry = bundle.geometry()
    rows, cols = bundle.sonar_shape
    auto: dict[int, list[Box]] = {}
    optical: dict[int, Path] = {}
    if source in (BoxSource.auto, BoxSource.manual_else_auto):
        from app.core.params import preset as make_preset
        from app.core.transfer import label_bundle

        params = make_preset(preset)
        total = len(bundle.sonar_frames)
        for n, result in enumerate(label_bundle(bundle, params, workers=workers), start=1):
            # An unpaired frame has no automatic labels at all (not an empty frame): leave it out.
            if result.optical_index >= 0:
                auto[result.sonar_index] = [d.box for d in result.boxes]
                optical[result.sonar_index] = bundle.optical_path(bundle.optical_frames[result.optical_index])
            if progress is not None:
                progress(n, total)
    items = []
    for i, rec in enumerate(bundle.sonar_frames):
        manual = (
            bundle.manual_sonar_boxes(rec)
            if source in (BoxSource.manual, BoxSource.manual_else_auto)
            else None
        )
        if source is BoxSource.truth:
            boxes = bundle.truth_sonar_boxes(rec)
            if boxes is None:
                continue
            is_manual = True
        elif source is BoxSource.manual:
            if manual is None:
                continue
            boxes, is_manual = manual, True
        elif source is BoxSource.manual_else_auto and manual is not None:
            boxes, is_manual = manual, True
        else:
            if i not in auto:
                continue
            boxes, is_manual = auto[i], False
        items.append(
            ExportItem(
                stem=rec.stem,
                image_path=bundle.sonar_path(rec),
                width=cols,
                height=rows,
                timestamp_s=rec.timestamp_s,
                boxes=list(boxes),
                is_manual=is_manual,
                geometry=geometry,
                auto_boxes=auto.get(i) if is_manual else None,
                optical_path=optical.get(i),
            )
        )
    if not items:
        raise InputError(f"the bundle has no frames with {source.value} boxes", file=str(bundle_path))
    return bundle, items


def optical_items(bundle_path: Path) -> tuple[Any, list[Any]]:
    """The bundle's optical frames that have a label file (labels/optical), as export items."""
    from app.core.bundle import load_bundle
    from app.core.exchange import ExportItem

    bundle = load_bundle(bundle_path)
    width, height = bundle.optical_size
    items = []
    for rec in bundle.optical_frames:
        boxes = bundle.optical_boxes(rec)
        if boxes is None:
            continue
        items.append(
            ExportItem(
                stem=rec.stem,
                image_path=bundle.optical_path(rec),
                width=width,
                height=height,
                timestamp_s=rec.timestamp_s,
                boxes=[Box(*b.xyxy, b.label) for b in boxes],
            )
        )
    if not items:
        raise InputError(
            "the bundle has no optical label files (labels/optical/<stem>.txt)", file=str(bundle_path)
        )
    return bundle, items


def _export_survey(survey_id: int, params: dict[str, Any], out: Path) -> dict[str, Any]:
    """Run an export job on a stored survey in this process and copy its .zip to ``out``."""
    import shutil

    from sqlmodel import Session

    from app.cli.server import run_job_with_progress
    from app.config import get_settings
    from app.db import engine_for
    from app.jobs.tasks.export import export_zip
    from app.migrate import upgrade_head
    from app.models import JobKind
    from app.services.jobs import submit_job

    if out.suffix.lower() != ".zip":
        raise InputError("with --survey, --out names the .zip to write", field="out")
    if out.exists():
        raise InputError("output exists; choose a new file", file=str(out))
    settings = get_settings()
    settings.ensure_dirs()
    upgrade_head(settings.db_url)
    with Session(engine_for(settings.db_url, immediate=True)) as session:
        job = submit_job(session=session, kind=JobKind.export, survey_id=survey_id, params=params)
        job_id = int(job.id)  # type: ignore[arg-type]
    with contextlib.redirect_stdout(sys.stderr):  # the progress bar; stdout stays for the result
        row = run_job_with_progress(job_id, "export")
    if row["status"] != "done":
        raise InputError(f"the export job {row['status']}: {row.get('error') or ''}".strip())
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".partial")
    shutil.copyfile(export_zip(settings.data_dir, job_id), tmp)
    tmp.replace(out)
    return dict(row["result"] or {}) | {"out": str(out), "job_id": job_id}


@cli.command("export")
@friendly_errors
def export_command(
    out: Annotated[
        Path, typer.Option("--out", help="Output folder (YOLO, Label Studio) or file (.zip, .json).")
    ],
    bundle: Annotated[Path | None, typer.Argument(help="Survey bundle (folder or .zip).")] = None,
    fmt: Annotated[Format, typer.Option("--format", help="Export format.")] = Format.yolo,
    boxes: Annotated[
        BoxSource, typer.Option("--boxes", help="Which sonar boxes to export.")
    ] = BoxSource.auto,
    preset: Annotated[str, typer.Option(help="Transfer preset for automatic boxes.")] = "default",
    view: Annotated[View, typer.Option(help="YOLO: polar images or rendered fan images.")] = View.polar,
    split: Annotated[str, typer.Option(help="YOLO: train,val[,test] fractions.")] = "0.75,0.25",
    seed: Annotated[int, typer.Option(help="YOLO: split seed.")] = 0,
    group_gap_s: Annotated[
        float,
        typer.Option("--group-gap", help="YOLO: frames closer than this (s) stay on one side of the split."),
    ] = 2.0,
    test_manual: Annotated[
        bool,
        typer.Option(
            "--test-manual",
            help="YOLO: manually labelled frames become the test set (with --boxes manual-else-auto).",
        ),
    ] = False,
    copy: Annotated[bool, typer.Option("--copy", help="YOLO: copy images instead of hard-linking.")] = False,
    bundle_images: Annotated[
        bool,
        typer.Option(
            "--bundle-images",
            help="Label Studio: put the images in the output (always so with --survey).",
        ),
    ] = False,
    model_version: Annotated[str, typer.Option(help="Label Studio: model_version of predictions.")] = "",
    workers: Annotated[int, typer.Option(help="Processes for the transfer.")] = max(1, os.cpu_count() or 1),
    optical: Annotated[
        bool,
        typer.Option(
            "--optical",
            help="Export the optical frames and their labels "
            "(labels/optical) instead, to train an optical detector.",
        ),
    ] = False,
    survey_id: Annotated[
        int | None,
        typer.Option(
            "--survey",
            help="Export this survey of the server's database (as the export job; --out is the .zip).",
        ),
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the report as JSON.")] = False,
) -> None:
    """Export a bundle's (or a stored survey's) sonar frames and boxes as YOLO, Label Studio or COCO."""
    from app.core.exchange import export_coco, export_labelstudio, export_yolo

    if survey_id is not None:
        if bundle is not None:
            raise InputError("give either a bundle or --survey", field="survey")
        choice = {
            BoxSource.auto: "auto",
            BoxSource.manual: "manual",
            BoxSource.manual_else_auto: "reviewed_else_auto",
        }.get(boxes)
        if choice is None:
            raise InputError("a stored survey exports auto, manual or manual-else-auto boxes", field="boxes")
        params = {
            "format": fmt.value,
            "boxes": choice,
            "view": view.value,
            "split": list(_parse_split(split)),
            "seed": seed,
            "group_gap_s": group_gap_s,
            "test_manual": test_manual,
            "link": not copy,
            "model_version": model_version or "knots-auto",
        }
        result = _export_survey(survey_id, params, out)
        typer.echo(json.dumps(result, indent=1) if as_json else f"exported survey {survey_id} to {out}")
        return
    if bundle is None:
        raise InputError("give a survey bundle (or --survey ID)", field="bundle")
    if optical:
        if view is View.fan:
            raise InputError("--optical exports the raw optical frames; leave out --view fan", field="view")
        survey, items = optical_items(bundle)
    else:
        with _progress("transfer", boxes in (BoxSource.auto, BoxSource.manual_else_auto)) as progress:
            survey, items = bundle_items(bundle, boxes, preset=preset, workers=workers, progress=progress)
    with _progress("export") as progress:
        if fmt is Format.yolo:
            report = export_yolo(
                items,
                out,
                survey.classes,
                split=_parse_split(split),
                seed=seed,
                group_gap_s=group_gap_s,
                test_manual=test_manual,
                view=view.value,
                link=not copy,
                progress=progress,
            )
        elif fmt is Format.labelstudio:
            report = export_labelstudio(
                items,
                out,
                survey.classes,
                bundle_images=bundle_images,
                model_version=model_version or f"knots-{preset}",
                progress=progress,
            )
        else:
            report = export_coco(items, out, survey.classes)
    result = report.as_dict()
    if as_json:
        typer.echo(json.dumps(result, indent=1))
    else:
        typer.echo(f"exported {report.n_items} frames, {report.n_boxes} boxes to {report.out}")
        if report.splits:
            typer.echo(
                "split: "
                + ", ".join(f"{k} {v}" for k, v in report.splits.items())
                + f" ({report.n_groups} time groups); version {report.version}"
            )
        for stem, reason in report.dropped_boxes[:20]:
            typer.echo(f"dropped a box of {stem}: {reason}", err=True)


def _guess_format(source: Path) -> Format:
    if source.is_dir() or (source.suffix.lower() == ".zip" and _zip_has_txt(source)):
        return Format.yolo
    if source.suffix.lower() == ".json":
        try:
            head = json.loads(source.read_text(encoding="utf-8"))
            if isinstance(head, dict) and "images" in head:
                return Format.coco
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            pass  # the importer reports the problem with its file and line
    return Format.labelstudio


def _zip_has_txt(path: Path) -> bool:
    import zipfile

    try:
        with zipfile.ZipFile(path) as zf:
            return any(n.endswith(".txt") for n in zf.namelist()) and not any(
                n.rsplit("/", 1)[-1] == "tasks.json" for n in zf.namelist()
            )
    except zipfile.BadZipFile:
        return False


def _print_import(report: Any, where: str, as_json: bool, extra: dict[str, Any] | None = None) -> None:
    if as_json:
        typer.echo(json.dumps(report.as_dict() | (extra or {}), indent=1))
        return
    typer.echo(f"imported {report.n_boxes} boxes for {len(report.matched)} frames into {where}")
    for name, reason in report.unmatched[:20]:
        typer.echo(f"not matched: {name}: {reason}", err=True)
    for name, reason in report.skipped_boxes[:20]:
        typer.echo(f"skipped: {name}: {reason}", err=True)
    for name, reason in (extra or {}).get("stored", {}).get("skipped_pairs", [])[:20]:
        typer.echo(f"not stored: {name}: {reason}", err=True)


def _import_into_survey(
    source: Path,
    fmt: Format,
    survey_id: int,
    modality: str,
    box_source: str,
    replace: bool,
    ls_source: str,
    as_json: bool,
    view: str = "polar",
) -> None:
    """Import into a survey of the server's database (KNOTS_DATA_DIR), as the import endpoint does."""
    from sqlmodel import Session

    from app.config import get_settings
    from app.db import engine_for
    from app.migrate import upgrade_head
    from app.models import BoxSource as DbSource
    from app.models import Modality
    from app.services.exchange import import_frames, read_import, store_imported
    from app.services.surveys import get_survey, survey_classes

    if modality not in ("sonar", "optical"):
        raise InputError("--modality must be sonar or optical", field="modality")
    if box_source not in ("imported", "manual"):
        raise InputError("--as must be imported or manual", field="as")
    settings = get_settings()
    settings.ensure_dirs()
    upgrade_head(settings.db_url)
    with Session(engine_for(settings.db_url, immediate=True)) as session:
        survey = get_survey(session=session, survey_id=survey_id)
        classes = survey_classes(session=session, survey_id=survey_id)
        frames, pairs_by_stem = import_frames(session=session, survey=survey, modality=Modality(modality))
        with tempfile.TemporaryDirectory(dir=settings.staging_dir) as work:
            report = read_import(
                source,
                fmt.value,
                survey=survey,
                modality=Modality(modality),
                frames=frames,
                classes=classes,
                work=Path(work),
                ls_source=ls_source,
                view=view,
            )
        stored = store_imported(
            session=session,
            survey=survey,
            report=report,
            pairs_by_stem=pairs_by_stem,
            modality=Modality(modality),
            source=DbSource(box_source),
            user_id=None,
            replace=replace,
        )
    _print_import(report, f"survey {survey_id} ({stored['boxes']} stored)", as_json, {"stored": stored})


@cli.command("import")
@friendly_errors
def import_command(
    source: Annotated[
        Path, typer.Argument(help="Label Studio JSON/.zip, YOLO label folder (or .zip) or COCO JSON.")
    ],
    bundle: Annotated[
        Path | None, typer.Option("--bundle", help="The survey bundle the labels belong to.")
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="With --bundle: folder for the imported boxes as YOLO "
            "label files (<stem>.txt with the bundle's class ids).",
        ),
    ] = None,
    survey_id: Annotated[
        int | None,
        typer.Option(
            "--survey", help="Import into this survey of the server's database (KNOTS_DATA_DIR) instead."
        ),
    ] = None,
    modality: Annotated[str, typer.Option(help="--survey: sonar or optical boxes.")] = "sonar",
    box_source: Annotated[
        str, typer.Option("--as", help="--survey: store as imported or manual boxes.")
    ] = "imported",
    replace: Annotated[
        bool, typer.Option(help="--survey: replace existing manual boxes of matched pairs.")
    ] = False,
    fmt: Annotated[
        Format | None, typer.Option("--format", help="Input format (guessed when left out).")
    ] = None,
    view: Annotated[View, typer.Option(help="YOLO: the labels were drawn on fan images.")] = View.polar,
    ls_source: Annotated[
        str, typer.Option("--ls-source", help="Label Studio: annotations or predictions.")
    ] = "annotations",
    as_json: Annotated[bool, typer.Option("--json", help="Print the report as JSON.")] = False,
) -> None:
    """Import boxes from another tool and report which frames they matched."""
    from app.core.bundle import load_bundle
    from app.core.exchange import import_coco, import_labelstudio, import_yolo

    if ls_source not in ("annotations", "predictions"):
        raise InputError("--ls-source must be annotations or predictions", field="ls-source")
    fmt = fmt or _guess_format(source)
    if survey_id is not None:
        if bundle is not None or out is not None:
            raise InputError("give either --survey, or --bundle with --out", field="survey")
        _import_into_survey(
            source, fmt, survey_id, modality, box_source, replace, ls_source, as_json, view.value
        )
        return
    if bundle is None or out is None:
        raise InputError(
            "give --bundle and --out (or --survey ID to import into the database)", field="bundle"
        )
    survey = load_bundle(bundle, check_images=False)
    rows, cols = survey.sonar_shape
    frames = {rec.stem: (cols, rows) for rec in survey.sonar_frames}
    if fmt is Format.yolo:
        if not source.is_dir():
            raise InputError("with --bundle, give YOLO labels as a folder", file=str(source))
        geometry = survey.geometry()
        report = import_yolo(
            source,
            frames,
            survey.classes,
            view=view.value,
            geometries=dict.fromkeys(frames, geometry) if view is View.fan else None,
        )
    elif fmt is Format.labelstudio:
        report = import_labelstudio(source, frames, survey.classes, source=ls_source)
    else:
        report = import_coco(source, frames, survey.classes)
    if out.exists() and any(out.iterdir()):
        raise InputError("output folder exists and is not empty; choose a new folder", file=str(out))
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=out.name + ".", dir=out.parent))
    for stem, boxes in report.boxes_by_stem.items():
        write_yolo(tmp / f"{stem}.txt", boxes, cols, rows, survey.classes)
    if out.exists():
        out.rmdir()
    tmp.rename(out)
    _print_import(report, str(out), as_json)


@cli.command("train")
@friendly_errors
def train_command(
    data: Annotated[Path, typer.Argument(help="data.yaml of a YOLO export.")],
    out: Annotated[Path, typer.Option("--out", help="Folder for the training run.")],
    model: Annotated[
        str, typer.Option(help="Architecture (.yaml) or starting weights (.pt).")
    ] = "yolo11n.yaml",
    epochs: Annotated[int, typer.Option()] = 100,
    patience: Annotated[int, typer.Option(help="Early-stopping patience in epochs (the paper: 100).")] = 100,
    imgsz: Annotated[int, typer.Option(help="Training image size (px).")] = 640,
    batch: Annotated[int, typer.Option()] = 16,
    device: Annotated[str, typer.Option(help="cpu, 0, 0,1, mps ...")] = "cpu",
    as_json: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
) -> None:
    """Train an Ultralytics YOLO detector on an export, offline, with per-epoch progress."""
    from app.ml.yolo import train

    def on_epoch(info: dict[str, Any]) -> bool:
        losses = " ".join(f"{k}={v:.4f}" for k, v in info["losses"].items())
        m = info["metrics"]
        typer.echo(
            f"epoch {info['epoch']}/{info['epochs']} {losses} P={m.get('precision', 0):.3f} "
            f"R={m.get('recall', 0):.3f} mAP50={m.get('map50', 0):.3f}",
            err=True,
        )
        return True

    with contextlib.redirect_stdout(sys.stderr):  # Ultralytics' bars and logs; stdout stays for the result
        result = train(
            data,
            out,
            model=model,
            epochs=epochs,
            patience=patience,
            imgsz=imgsz,
            batch=batch,
            device=device,
            on_epoch=on_epoch,
        )
    summary = {
        "best_weights": str(result.best_weights),
        "epochs_run": result.epochs_run,
        "metrics": result.metrics,
        "elapsed_s": round(result.elapsed_s, 2),
    }
    typer.echo(
        json.dumps(summary, indent=1)
        if as_json
        else f"best weights: {result.best_weights}\n"
        + "  ".join(f"{k} {v:.3f}" for k, v in result.metrics.items())
    )


def _parse_mapping(values: list[str]) -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for text in values:
        if "=" not in text:
            raise InputError(
                f"--map takes MODEL_CLASS=SURVEY_CLASS (or MODEL_CLASS= to ignore), got {text!r}", field="map"
            )
        key, value = text.split("=", 1)
        out[key.strip()] = value.strip() or None
    return out


@cli.command("predict")
@friendly_errors
def predict_command(
    weights: Annotated[Path, typer.Argument(help="Ultralytics .pt detection model.")],
    bundle: Annotated[Path, typer.Argument(help="Survey bundle whose sonar frames to run it on.")],
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Write detections as YOLO label files (with scores, polar) here."),
    ] = None,
    against: Annotated[
        BoxSource | None,
        typer.Option(help="Score the detections against these boxes: precision, recall, mAP50."),
    ] = None,
    view: Annotated[View, typer.Option(help="Run on polar frames or on rendered fan frames.")] = View.polar,
    conf: Annotated[float, typer.Option(help="Confidence threshold.")] = 0.25,
    imgsz: Annotated[int | None, typer.Option(help="Inference image size (default: the model's).")] = None,
    mapping: Annotated[list[str] | None, typer.Option("--map", help="MODEL_CLASS=SURVEY_CLASS.")] = None,
    preset: Annotated[str, typer.Option(help="Preset for --against auto.")] = "default",
    device: Annotated[str, typer.Option()] = "cpu",
    as_json: Annotated[bool, typer.Option("--json", help="Print metrics as JSON.")] = False,
) -> None:
    """Run a YOLO model over a bundle's sonar frames; optionally score it (the paper's Tables II-V)."""
    from app.core.bundle import load_bundle
    from app.core.geometry import fan_box_to_polar, polar_box_to_fan, polar_to_fan
    from app.core.metrics import detection_metrics
    from app.ml.yolo import load_detector

    survey = load_bundle(bundle)
    detector = load_detector(weights, survey.classes, _parse_mapping(mapping or []), device=device)
    geometry = survey.geometry()
    if against is not None:
        with _progress("transfer", against in (BoxSource.auto, BoxSource.manual_else_auto)) as progress:
            _, items = bundle_items(bundle, against, preset=preset, progress=progress)
        refs = {it.stem: it.boxes for it in items}
        records = [r for r in survey.sonar_frames if r.stem in refs]
    else:
        refs = {}
        records = list(survey.sonar_frames)
    predictions: dict[str, list[Box]] = {}
    chunk = 32
    with _progress("predict") as progress, contextlib.redirect_stdout(sys.stderr):
        for start in range(0, len(records), chunk):
            recs = records[start : start + chunk]
            images = [survey.read_sonar(r) for r in recs]
            if view is View.fan:
                images = [polar_to_fan(im, geometry) for im in images]
            for rec, boxes in zip(recs, detector.predict(images, conf=conf, imgsz=imgsz), strict=True):
                predictions[rec.stem] = boxes
            progress(min(start + chunk, len(records)), len(records))
    rows, cols = survey.sonar_shape
    if out is not None:
        if out.exists() and any(out.iterdir()):
            raise InputError("output folder exists and is not empty; choose a new folder", file=str(out))
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=out.name + ".", dir=out.parent))
        for stem, boxes in predictions.items():
            polar = (
                boxes
                if view is View.polar
                else [Box(*fan_box_to_polar(b.xyxy, geometry), b.label, b.score) for b in boxes]
            )
            write_yolo(
                tmp / f"{stem}.txt",
                [b for b in polar if b.x1 > b.x0 and b.y1 > b.y0],
                cols,
                rows,
                survey.classes,
            )
        if out.exists():
            out.rmdir()
        tmp.rename(out)
    if against is None:
        n = sum(len(v) for v in predictions.values())
        typer.echo(f"{n} detections on {len(predictions)} frames" + (f", written to {out}" if out else ""))
        return
    stems = list(refs)
    ref_lists = [refs[s] for s in stems]
    if view is View.fan:
        # the model sees fan images, so it is scored in fan coordinates, as the paper's cartesian model
        ref_lists = [
            [Box(*polar_box_to_fan(b.xyxy, geometry), b.label) for b in boxes] for boxes in ref_lists
        ]
    table = detection_metrics([predictions[s] for s in stems], ref_lists, survey.classes)
    if as_json:
        typer.echo(json.dumps(table, indent=1))
        return
    typer.echo(f"{'class':10s} {'images':>7s} {'instances':>9s} {'P':>6s} {'R':>6s} {'mAP50':>6s}")
    for name, row in table.items():
        typer.echo(
            f"{name:10s} {row['images']:7d} {row['instances']:9d} {row['precision']:6.3f} "
            f"{row['recall']:6.3f} {row['map50']:6.3f}"
        )
