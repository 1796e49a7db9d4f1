"""Box matching, the paper's IOU table (Table I) and detection metrics (Tables II-V).

Matching is per frame and per class, one-to-one, best IOU first. Detection metrics follow
Ultralytics' ``ap_per_class``: detections sorted by confidence, cumulative TP/FP, the
precision envelope and a 101-point interpolated AP integrated with the trapezoid rule;
precision and recall are read at the confidence that maximises the (smoothed) mean F1.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, fields
from typing import Any, Self

import numpy as np

from app.core.boxes import Box, iou

ALL = "all"


@dataclass(frozen=True)
class Match:
    """One automatic box paired with one reference box (either side may be None)."""

    auto_index: int | None
    ref_index: int | None
    iou: float
    label: str

    @property
    def is_miss(self) -> bool:
        return self.auto_index is None

    @property
    def is_false_positive(self) -> bool:
        return self.ref_index is None


@dataclass(frozen=True)
class IouValue:
    """The IOU of one reference box (0 for a miss) with the reference box itself, for binning."""

    label: str
    iou: float
    ref: Box
    auto: Box | None
    frame: int


def _iou_matrix(a: Sequence[Box], b: Sequence[Box]) -> np.ndarray:
    """Pairwise IOU matrix (len(a) x len(b)) of two box lists, vectorised."""
    if not a or not b:
        return np.zeros((len(a), len(b)))
    pa = np.array([x.xyxy for x in a], dtype=np.float64)
    pb = np.array([x.xyxy for x in b], dtype=np.float64)
    ix = np.minimum(pa[:, None, 2], pb[None, :, 2]) - np.maximum(pa[:, None, 0], pb[None, :, 0])
    iy = np.minimum(pa[:, None, 3], pb[None, :, 3]) - np.maximum(pa[:, None, 1], pb[None, :, 1])
    inter = np.clip(ix, 0, None) * np.clip(iy, 0, None)
    area_a = np.clip(pa[:, 2] - pa[:, 0], 0, None) * np.clip(pa[:, 3] - pa[:, 1], 0, None)
    area_b = np.clip(pb[:, 2] - pb[:, 0], 0, None) * np.clip(pb[:, 3] - pb[:, 1], 0, None)
    union = area_a[:, None] + area_b[None, :] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(union > 0, inter / union, 0.0)
    return out


def _greedy_pairs(ious: np.ndarray, min_iou: float) -> list[tuple[int, int, float]]:
    """One-to-one pairs (row, col, iou) taking the highest IOU first; ties keep input order."""
    if ious.size == 0:
        return []
    rows, cols = np.nonzero(ious >= min_iou) if min_iou > 0 else np.nonzero(ious > 0)
    if rows.size == 0:
        return []
    vals = ious[rows, cols]
    order = np.lexsort((cols, rows, -vals))  # stable: best IOU, then lowest indices
    used_r: set[int] = set()
    used_c: set[int] = set()
    pairs: list[tuple[int, int, float]] = []
    for k in order:
        r, c = int(rows[k]), int(cols[k])
        if r in used_r or c in used_c:
            continue
        used_r.add(r)
        used_c.add(c)
        pairs.append((r, c, float(vals[k])))
    return pairs


def match_boxes(auto: Sequence[Box], ref: Sequence[Box]) -> list[Match]:
    """Match automatic to reference boxes of one frame, per class, one-to-one, best IOU first.

    Boxes that overlap nothing of their class stay unmatched: an automatic one is a false
    positive (``ref_index`` None), a reference one a miss (``auto_index`` None, IOU 0).
    """
    matches: list[Match] = []
    labels = list(dict.fromkeys([b.label for b in ref] + [b.label for b in auto]))
    for label in labels:
        ai = [i for i, b in enumerate(auto) if b.label == label]
        ri = [i for i, b in enumerate(ref) if b.label == label]
        m = _iou_matrix([auto[i] for i in ai], [ref[i] for i in ri])
        pairs = _greedy_pairs(m, 0.0)
        used_a = {p[0] for p in pairs}
        used_r = {p[1] for p in pairs}
        for r, c, value in pairs:
            matches.append(Match(ai[r], ri[c], value, label))
        for c in range(len(ri)):
            if c not in used_r:
                matches.append(Match(None, ri[c], 0.0, label))
        for r in range(len(ai)):
            if r not in used_a:
                matches.append(Match(ai[r], None, 0.0, label))
    return matches


FramePairs = Iterable[tuple[Sequence[Box], Sequence[Box]]]


class Columns:
    """Mixin for a frozen dataclass of equal-length arrays, one per field (20 000 rows and more:
    columns, not objects): ``empty()`` gives none, ``concat`` puts sets one after the other."""

    @classmethod
    def empty(cls) -> Self:
        raise NotImplementedError

    @classmethod
    def concat(cls, parts: Sequence[Self]) -> Self:
        none = cls.empty()
        names = [f.name for f in fields(none)]  # type: ignore[arg-type]  # a dataclass by contract
        arrays: list[Any] = [np.concatenate([getattr(x, n) for x in (none, *parts)]) for n in names]
        return cls(*arrays)


@dataclass(frozen=True)
class FrameBoxes:
    """The boxes of many frames as arrays, in frame order and, within a frame, in list order."""

    frame: np.ndarray  # (n,) int64, non-decreasing
    xyxy: np.ndarray  # (n, 4) float64
    label: np.ndarray  # (n,) str
    n_frames: int

    @classmethod
    def from_lists(cls, frames: Sequence[Sequence[Box]]) -> FrameBoxes:
        flat = [b for boxes in frames for b in boxes]
        return cls(
            frame=np.repeat(np.arange(len(frames), dtype=np.int64), [len(boxes) for boxes in frames]),
            xyxy=np.array([b.xyxy for b in flat], dtype=np.float64).reshape(-1, 4),
            label=np.array([b.label for b in flat], dtype=str),
            n_frames=len(frames),
        )

    @classmethod
    def concat(cls, parts: Sequence[FrameBoxes]) -> FrameBoxes:
        """The frames of every part one after the other."""
        offsets = np.cumsum([0, *(p.n_frames for p in parts)])
        shifted = [p.frame + o for p, o in zip(parts, offsets[:-1], strict=True)]
        return cls(
            frame=np.concatenate([np.zeros(0, np.int64), *shifted]),
            xyxy=np.concatenate([np.zeros((0, 4)), *(p.xyxy for p in parts)]),
            label=np.concatenate([np.zeros(0, dtype=str), *(p.label for p in parts)]),
            n_frames=int(offsets[-1]),
        )

    def __len__(self) -> int:
        return int(self.frame.size)


@dataclass(frozen=True)
class FrameMatching:
    """`match_boxes` over many frames at once, as indices into the automatic and reference boxes.

    ``ref``, ``auto`` and ``iou`` hold one entry per reference box in the order of `iou_values`
    (per frame, per class in order of first appearance, the matches best IOU first, then the misses),
    ``auto`` -1 and ``iou`` 0 for a miss; ``false_positives`` the unmatched automatic boxes, in order.
    """

    ref: np.ndarray
    auto: np.ndarray
    iou: np.ndarray
    false_positives: np.ndarray


def match_frames(auto: FrameBoxes, ref: FrameBoxes) -> FrameMatching:
    """Match automatic to reference boxes per frame and class, one-to-one, best IOU first (ties by
    lower automatic, then reference index): what `match_boxes` does frame by frame, vectorised."""
    n_auto, n_ref = len(auto), len(ref)
    if n_auto + n_ref == 0:
        empty = np.zeros(0, np.int64)
        return FrameMatching(empty, empty, np.zeros(0), empty)
    # A group is one class in one frame, keyed by its first position in the frame's reference boxes
    # followed by its automatic ones: sorting by the key orders groups as match_boxes visits them.
    frames = np.concatenate([ref.frame, auto.frame])
    side = np.concatenate([np.zeros(n_ref, np.int64), np.ones(n_auto, np.int64)])
    position = np.empty(n_ref + n_auto, np.int64)
    position[np.lexsort((np.arange(n_ref + n_auto), side, frames))] = np.arange(n_ref + n_auto)
    labels, label_code = np.unique(np.concatenate([ref.label, auto.label]), return_inverse=True)
    _, group = np.unique(frames * labels.size + label_code.reshape(-1), return_inverse=True)
    group = group.reshape(-1)
    n_groups = int(group.max()) + 1
    first = np.full(n_groups, np.iinfo(np.int64).max, np.int64)
    np.minimum.at(first, group, position)
    key = first[group]
    ref_key, auto_key = key[:n_ref], key[n_ref:]
    ref_group, auto_group = group[:n_ref], group[n_ref:]

    # Candidates: every (automatic, reference) pair of the same group.
    ref_order = np.argsort(ref_group, kind="stable")
    ref_start = np.searchsorted(ref_group[ref_order], np.arange(n_groups))
    per_auto = np.bincount(ref_group, minlength=n_groups)[auto_group] if n_ref else np.zeros(n_auto, np.int64)
    rows = np.repeat(np.arange(n_auto), per_auto)
    offset = np.arange(rows.size) - np.repeat(np.cumsum(per_auto) - per_auto, per_auto)
    cols = ref_order[ref_start[auto_group[rows]] + offset] if rows.size else np.zeros(0, np.int64)
    # The IOU as _iou_matrix computes it, operation for operation (so ties stay ties).
    a, b = auto.xyxy[rows], ref.xyxy[cols]
    ix = np.minimum(a[:, 2], b[:, 2]) - np.maximum(a[:, 0], b[:, 0])
    iy = np.minimum(a[:, 3], b[:, 3]) - np.maximum(a[:, 1], b[:, 1])
    inter = np.clip(ix, 0, None) * np.clip(iy, 0, None)
    area_a = np.clip(a[:, 2] - a[:, 0], 0, None) * np.clip(a[:, 3] - a[:, 1], 0, None)
    area_b = np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)
    union = area_a + area_b - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        ious = np.where(union > 0, inter / union, 0.0)
    overlap = ious > 0
    rows, cols, ious = rows[overlap], cols[overlap], ious[overlap]
    order = np.lexsort((cols, rows, -ious))
    rows, cols, ious = rows[order], cols[order], ious[order]

    # Greedy in rounds: a candidate first (in that order) among the live ones of both its automatic and
    # its reference box is the one greedy takes there, so a round takes all of those at once and drops
    # the candidates of the boxes they used.
    taken = np.zeros(rows.size, bool)
    live = np.ones(rows.size, bool)
    used_auto = np.zeros(n_auto, bool)
    used_ref = np.zeros(n_ref, bool)
    while live.any():
        idx = np.flatnonzero(live)
        first_of_auto = np.zeros(idx.size, bool)
        first_of_auto[np.unique(rows[idx], return_index=True)[1]] = True
        first_of_ref = np.zeros(idx.size, bool)
        first_of_ref[np.unique(cols[idx], return_index=True)[1]] = True
        take = idx[first_of_auto & first_of_ref]
        taken[take] = True
        used_auto[rows[take]] = True
        used_ref[cols[take]] = True
        live &= ~used_auto[rows] & ~used_ref[cols]

    matched = np.flatnonzero(taken)  # in greedy order within each group
    missed = np.flatnonzero(~used_ref)
    value_ref = np.concatenate([cols[matched], missed])
    value_auto = np.concatenate([rows[matched], np.full(missed.size, -1, np.int64)])
    value_iou = np.concatenate([ious[matched], np.zeros(missed.size)])
    rank = np.concatenate([matched, missed])
    kind = np.concatenate([np.zeros(matched.size, np.int64), np.ones(missed.size, np.int64)])
    out = np.lexsort((rank, kind, ref_key[value_ref])) if value_ref.size else np.zeros(0, np.int64)
    extra = np.flatnonzero(~used_auto)
    extra = extra[np.lexsort((extra, auto_key[extra]))] if extra.size else extra
    return FrameMatching(value_ref[out], value_auto[out], value_iou[out], extra)


def _pairs_arrays(
    frames: FramePairs,
) -> tuple[list[Sequence[Box]], list[Sequence[Box]], FrameBoxes, FrameBoxes]:
    autos: list[Sequence[Box]] = []
    refs: list[Sequence[Box]] = []
    for auto, ref in frames:
        autos.append(auto)
        refs.append(ref)
    return autos, refs, FrameBoxes.from_lists(autos), FrameBoxes.from_lists(refs)


def iou_values(frames: FramePairs) -> tuple[list[IouValue], list[IouValue]]:
    """Per reference box IOU values (a miss counts 0) and the unmatched automatic boxes.

    Returns ``(values, false_positives)``; each value carries its reference box so callers can
    bin IOU by range (row) or bearing (column). False positives carry the automatic box in
    ``auto`` and in ``ref`` (there is no reference), with IOU 0.
    """
    autos, refs, auto, ref = _pairs_arrays(frames)
    flat_auto = [b for boxes in autos for b in boxes]
    flat_ref = [b for boxes in refs for b in boxes]
    m = match_frames(auto, ref)
    values = [
        IouValue(flat_ref[r].label, i, flat_ref[r], flat_auto[a] if a >= 0 else None, int(ref.frame[r]))
        for r, a, i in zip(m.ref.tolist(), m.auto.tolist(), m.iou.tolist(), strict=True)
    ]
    extras = [
        IouValue(flat_auto[a].label, 0.0, flat_auto[a], flat_auto[a], int(auto.frame[a]))
        for a in m.false_positives.tolist()
    ]
    return values, extras


def _mean_se(values: np.ndarray) -> tuple[float, float]:
    """Mean and sigma/sqrt(N) (population sigma, as the paper's Delta x = sigma/sqrt(N))."""
    if not values.size:
        return 0.0, 0.0
    arr = np.asarray(values, dtype=np.float64)
    return float(arr.mean()), float(arr.std() / math.sqrt(arr.size))


def _table_row(ious: np.ndarray, false_positives: int) -> dict[str, float | int]:
    overlap = ious[ious > 0]
    mean, se = _mean_se(ious)
    mean_o, se_o = _mean_se(overlap)
    return {
        "n": int(ious.size),
        "n_overlap": int(overlap.size),
        "n_iou_gt_05": int(np.count_nonzero(ious > 0.5)),
        "mean_iou": mean,
        "mean_iou_se": se,
        "mean_iou_overlap": mean_o,
        "mean_iou_overlap_se": se_o,
        "misses": int(np.count_nonzero(ious == 0)),
        "false_positives": false_positives,
    }


def iou_table(frames: FramePairs, classes: Sequence[str]) -> dict[str, dict[str, float | int]]:
    """The paper's Table I per class and for "all", from (automatic, reference) boxes per frame.

    ``misses`` counts reference boxes with no overlapping automatic box of their class (IOU 0);
    ``false_positives`` counts automatic boxes left unmatched. Classes outside ``classes`` are
    still counted in "all".
    """
    _, _, auto, ref = _pairs_arrays(frames)
    return matching_table(match_frames(auto, ref), auto, ref, classes)


def matching_table(
    m: FrameMatching, auto: FrameBoxes, ref: FrameBoxes, classes: Sequence[str]
) -> dict[str, dict[str, float | int]]:
    """Table I of a `match_frames` result (see `iou_table`)."""
    value_label = ref.label[m.ref]
    extra_label = auto.label[m.false_positives]
    table: dict[str, dict[str, float | int]] = {}
    for name in classes:
        table[name] = _table_row(m.iou[value_label == name], int(np.count_nonzero(extra_label == name)))
    table[ALL] = _table_row(m.iou, int(m.false_positives.size))
    return table


# --- detection metrics (Ultralytics-style) ----------------------------------------------

_AP_X = np.linspace(0, 1, 101)
_CONF_X = np.linspace(0, 1, 1000)


def compute_ap(recall: np.ndarray, precision: np.ndarray) -> float:
    """Average precision: precision envelope, 101-point interpolation, trapezoid integral."""
    mrec = np.concatenate(([0.0], recall, [recall[-1] if len(recall) else 1.0], [1.0]))
    mpre = np.concatenate(([1.0], precision, [0.0], [0.0]))
    mpre = np.flip(np.maximum.accumulate(np.flip(mpre)))
    return float(np.trapezoid(np.interp(_AP_X, mrec, mpre), _AP_X))


def _smooth(y: np.ndarray, f: float = 0.05) -> np.ndarray:
    """Box filter of width fraction f, as Ultralytics smooths the F1 curve."""
    nf = round(len(y) * f * 2) // 2 + 1
    p = np.ones(nf // 2)
    yp = np.concatenate((p * y[0], y, p * y[-1]), 0)
    return np.convolve(yp, np.ones(nf) / nf, mode="valid")


def _true_positives(preds: Sequence[Box], refs: Sequence[Box], iou_threshold: float) -> np.ndarray:
    """Mark each prediction TP when it takes a same-class reference at IOU >= threshold.

    Greedy one-to-one by highest IOU, as Ultralytics' ``match_predictions``.
    """
    tp = np.zeros(len(preds), dtype=bool)
    m = _iou_matrix(preds, refs)
    if m.size:
        same = np.array([[p.label == r.label for r in refs] for p in preds], dtype=bool)
        m = np.where(same, m, 0.0)
        for r, _c, _v in _greedy_pairs(m, iou_threshold):
            tp[r] = True
    return tp


def detection_metrics(
    predictions: Sequence[Sequence[Box]],
    references: Sequence[Sequence[Box]],
    classes: Sequence[str],
    iou_threshold: float = 0.5,
) -> dict[str, dict[str, float | int]]:
    """Precision, recall and mAP50 per class and "all" (the layout of the paper's Tables II-V).

    ``predictions[i]`` and ``references[i]`` are the boxes of image i; predictions carry
    ``score`` (None counts as 1). "all" averages over the classes that have reference boxes,
    as Ultralytics does; a class without reference boxes reports zeros.
    """
    if len(predictions) != len(references):
        raise ValueError(f"{len(predictions)} prediction lists for {len(references)} reference lists")
    index = {name: i for i, name in enumerate(classes)}
    tps: list[np.ndarray] = []
    confs: list[float] = []
    pred_cls: list[int] = []
    target_cls: list[int] = []
    images = np.zeros(len(classes), dtype=int)
    for preds, refs in zip(predictions, references, strict=True):
        preds = [p for p in preds if p.label in index]
        refs = [r for r in refs if r.label in index]
        tps.append(_true_positives(preds, refs, iou_threshold))
        confs.extend(1.0 if p.score is None else float(p.score) for p in preds)
        pred_cls.extend(index[p.label] for p in preds)
        target_cls.extend(index[r.label] for r in refs)
        for c in {index[r.label] for r in refs}:
            images[c] += 1
    tp = np.concatenate(tps) if tps else np.zeros(0, dtype=bool)
    conf = np.asarray(confs, dtype=np.float64)
    pcls = np.asarray(pred_cls, dtype=int)
    tcls = np.asarray(target_cls, dtype=int)
    order = np.argsort(-conf, kind="stable")
    tp, conf, pcls = tp[order], conf[order], pcls[order]

    nc = len(classes)
    n_targets = np.bincount(tcls, minlength=nc) if tcls.size else np.zeros(nc, dtype=int)
    ap = np.zeros(nc)
    p_curve = np.zeros((nc, _CONF_X.size))
    r_curve = np.zeros((nc, _CONF_X.size))
    for c in range(nc):
        sel = pcls == c
        n_l, n_p = int(n_targets[c]), int(sel.sum())
        if n_p == 0 or n_l == 0:
            continue
        tpc = np.cumsum(tp[sel])
        fpc = np.cumsum(~tp[sel])
        recall = tpc / (n_l + 1e-16)
        precision = tpc / (tpc + fpc)
        r_curve[c] = np.interp(-_CONF_X, -conf[sel], recall, left=0)
        p_curve[c] = np.interp(-_CONF_X, -conf[sel], precision, left=1)
        ap[c] = compute_ap(recall, precision)

    present = n_targets > 0
    f1_curve = 2 * p_curve * r_curve / (p_curve + r_curve + 1e-16)
    best = int(_smooth(f1_curve[present].mean(0), 0.1).argmax()) if present.any() else 0
    p, r = p_curve[:, best], r_curve[:, best]

    out: dict[str, dict[str, float | int]] = {}
    for c, name in enumerate(classes):
        has = bool(present[c])
        out[name] = {
            "images": int(images[c]),
            "instances": int(n_targets[c]),
            "precision": float(p[c]) if has else 0.0,
            "recall": float(r[c]) if has else 0.0,
            "map50": float(ap[c]) if has else 0.0,
        }
    out[ALL] = {
        "images": len(references) if references else 0,
        "instances": int(n_targets.sum()),
        "precision": float(p[present].mean()) if present.any() else 0.0,
        "recall": float(r[present].mean()) if present.any() else 0.0,
        "map50": float(ap[present].mean()) if present.any() else 0.0,
    }
    return out


__all__ = [
    "ALL",
    "FrameBoxes",
    "FrameMatching",
    "IouValue",
    "Match",
    "compute_ap",
    "detection_metrics",
    "iou",
    "iou_table",
    "iou_values",
    "match_boxes",
    "match_frames",
    "matching_table",
]
