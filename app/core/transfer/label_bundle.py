"""The transfer over every paired frame of a bundle, in one process or several."""

from __future__ import annotations

import json
import math
import multiprocessing
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2

from app.core.boxes import Box
from app.core.errors import InputError
from app.core.params import CLASS_SIZE_BOUNDS_M, TransferParams
from app.core.transfer.results import Miss, SonarDetection
from app.core.transfer.run import transfer

if TYPE_CHECKING:
    from app.core.bundle import Bundle


def survey_class_sizes(root: Path) -> dict[str, float]:
    """``class_sizes_m`` of a bundle's survey.json (optional; {} when absent), checked."""
    path = Path(root) / "survey.json"
    try:
        survey = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        return {}  # the bundle loader reports a broken survey.json
    sizes = survey.get("class_sizes_m") if isinstance(survey, dict) else None
    if sizes is None:
        return {}
    lo, hi = CLASS_SIZE_BOUNDS_M
    if not isinstance(sizes, dict) or not all(
        isinstance(k, str)
        and isinstance(v, int | float)
        and not isinstance(v, bool)
        and math.isfinite(v)
        and lo <= v <= hi
        for k, v in sizes.items()
    ):
        raise InputError(
            f'must be an object of class name -> metres in [{lo:g}, {hi:g}], e.g. {{"person": 1.7}}',
            file="survey.json",
            field="class_sizes_m",
        )
    return {k: float(v) for k, v in sizes.items()}


def classes_without_size(bundle: Bundle, params: TransferParams) -> list[str]:
    """The survey's classes that have no size (the range prior is off for them)."""
    sizes = {**survey_class_sizes(bundle.root), **params.class_sizes_m}
    return [c for c in bundle.classes if c not in sizes]


@dataclass
class PairResult:
    """The transfer result of one sonar frame of a bundle (no stage images, to stay small)."""

    sonar_index: int
    optical_index: int  # -1 when unpaired
    boxes: list[SonarDetection]
    misses: list[Miss]
    bands: list[tuple[float, float]]
    optical_boxes: list[Box] | None


_WORKER: dict[str, object] = {}


def _worker_init(root: str, params: TransferParams) -> None:
    from app.core.bundle import load_bundle

    cv2.setNumThreads(1)  # one process per core; OpenCV threads would only compete
    _WORKER["bundle"] = load_bundle(Path(root), check_images=False)
    _WORKER["params"] = params


def _label_one(bundle: Bundle, params: TransferParams, sonar_index: int, optical_index: int) -> PairResult:
    sonar_rec = bundle.sonar_frames[sonar_index]
    if optical_index < 0:
        return PairResult(sonar_index, -1, [], [], [], None)
    optical_rec = bundle.optical_frames[optical_index]
    optical_boxes = bundle.optical_boxes(optical_rec)
    if not optical_boxes:
        return PairResult(sonar_index, optical_index, [], [], [], optical_boxes)
    image = bundle.read_sonar(sonar_rec)
    result = transfer(image, bundle.geometry(), optical_boxes, bundle.camera, params)
    return PairResult(sonar_index, optical_index, result.boxes, result.misses, result.bands, optical_boxes)


def _worker_run(task: tuple[int, int]) -> PairResult:
    bundle: Bundle = _WORKER["bundle"]  # type: ignore[assignment]
    params = _WORKER["params"]
    assert isinstance(params, TransferParams)
    return _label_one(bundle, params, *task)


def label_bundle(
    bundle: Bundle,
    params: TransferParams,
    *,
    max_gap_s: float = 0.05,
    workers: int = 1,
    indices: list[int] | None = None,
) -> Iterator[PairResult]:
    """Transfer the optical boxes of every paired sonar frame, in sonar order, over ``workers`` processes.

    The survey's ``class_sizes_m`` (survey.json) fill in the sizes ``params`` does not give.
    """
    from app.core.bundle import pair_bundle

    params = params.with_class_sizes(survey_class_sizes(bundle.root))
    pairing = pair_bundle(bundle, max_gap_s)
    order = indices if indices is not None else list(range(len(bundle.sonar_frames)))
    tasks = [(i, int(pairing.optical_index[i])) for i in order]
    if workers <= 1 or len(tasks) < 2 * workers:
        for task in tasks:
            yield _label_one(bundle, params, *task)
        return
    context = multiprocessing.get_context("spawn" if sys.platform == "darwin" else "forkserver")
    with context.Pool(workers, initializer=_worker_init, initargs=(str(bundle.root), params)) as pool:
        yield from pool.imap(_worker_run, tasks, chunksize=8)
