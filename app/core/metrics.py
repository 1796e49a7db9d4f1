"""Box matching, the paper's IOU table (Table I) and detection metrics (Tables II-V).

Matching is per frame and per class, one-to-one, best IOU first. Detection metrics follow
Ultralytics' ``ap_per_class``: detections sorted by confidence, cumulative TP/FP, the
precision envelope and a 101-point interpolated AP integrated with the trapezoid rule;
precision and recall are read at the confidence that maximises the (smoothed) mean F1.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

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


def iou_values(frames: FramePairs) -> tuple[list[IouValue], list[IouValue]]:
    """Per reference box IOU values (a miss counts 0) and the unmatched automatic boxes.

    Returns ``(values, false_positives)``; each value carries its reference box so callers can
    bin IOU by range (row) or bearing (column). False positives carry the automatic box in
    ``auto`` and in ``ref`` (there is no reference), with IOU 0.
    """
    values: list[IouValue] = []
    extras: list[IouValue] = []
    for frame_no, (auto, ref) in enumerate(frames):
        for m in match_boxes(auto, ref):
            if m.ref_index is None:
                box = auto[m.auto_index]  # type: ignore[index]
                extras.append(IouValue(m.label, 0.0, box, box, frame_no))
            else:
                a = auto[m.auto_index] if m.auto_index is not None else None
                values.append(IouValue(m.label, m.iou, ref[m.ref_index], a, frame_no))
    return values, extras


def _mean_se(values: Sequence[float]) -> tuple[float, float]:
    """Mean and sigma/sqrt(N) (population sigma, as the paper's Delta x = sigma/sqrt(N))."""
    if not values:
        return 0.0, 0.0
    arr = np.asarray(values, dtype=np.float64)
    return float(arr.mean()), float(arr.std() / math.sqrt(arr.size))


def _table_row(ious: Sequence[float], false_positives: int) -> dict[str, float | int]:
    overlap = [v for v in ious if v > 0]
    mean, se = _mean_se(ious)
    mean_o, se_o = _mean_se(overlap)
    return {
        "n": len(ious),
        "n_overlap": len(overlap),
        "n_iou_gt_05": sum(1 for v in ious if v > 0.5),
        "mean_iou": mean,
        "mean_iou_se": se,
        "mean_iou_overlap": mean_o,
        "mean_iou_overlap_se": se_o,
        "misses": sum(1 for v in ious if v == 0),
        "false_positives": false_positives,
    }


def iou_table(frames: FramePairs, classes: Sequence[str]) -> dict[str, dict[str, float | int]]:
    """The paper's Table I per class and for "all", from (automatic, reference) boxes per frame.

    ``misses`` counts reference boxes with no overlapping automatic box of their class (IOU 0);
    ``false_positives`` counts automatic boxes left unmatched. Classes outside ``classes`` are
    still counted in "all".
    """
    values, extras = iou_values(frames)
    table: dict[str, dict[str, float | int]] = {}
    for name in classes:
        table[name] = _table_row(
            [v.iou for v in values if v.label == name], sum(1 for e in extras if e.label == name)
        )
    table[ALL] = _table_row([v.iou for v in values], len(extras))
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
    "IouValue",
    "Match",
    "compute_ap",
    "detection_metrics",
    "iou",
    "iou_table",
    "iou_values",
    "match_boxes",
]
