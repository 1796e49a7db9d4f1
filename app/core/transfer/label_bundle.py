"""The transfer over every paired frame of a bundle, in one process or several."""

from __future__ import annotations

import multiprocessing
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2

from app.core.boxes import Box
from app.core.params import TransferParams
from app.core.transfer.results import Miss, SonarDetection
from app.core.transfer.run import transfer

if TYPE_CHECKING:
    from app.core.bundle import Bundle


def classes_without_size(bundle: Bundle, params: TransferParams) -> list[str]:
    """The survey's classes that have no size (the range prior is off for them)."""
    sizes = {**bundle.class_sizes_m, **params.class_sizes_m}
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

    params = params.with_class_sizes(bundle.class_sizes_m)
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
