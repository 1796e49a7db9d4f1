"""The review order by confidence, measured: share of bad automatic boxes met against share of pairs reviewed.

A bad box is an automatic sonar box whose IOU with its matched reference box (truth, or a reviewer's
manual box) is below 0.5, or that matches none. Pairs are reviewed least confident first, as the
pair list's `order=confidence` walks them (ties by pair id, pairs without a confidence last).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.core.boxes import Box
from app.core.metrics import Columns, match_boxes

BAD_IOU = 0.5
REVIEW_SHARES = (0.05, 0.10, 0.20, 0.30, 0.50)


# The curve is drawn from at most this many points (exact where drawn): a chart has no more pixels.
MAX_CURVE_POINTS = 501


@dataclass(frozen=True)
class PairChecks(Columns):
    """Pairs as the curve sees them, one array entry per pair: id, confidence (NaN: none) and how
    many automatic boxes are bad."""

    pair_id: np.ndarray
    confidence: np.ndarray
    n_auto: np.ndarray
    n_bad: np.ndarray

    @classmethod
    def of(
        cls,
        pair_ids: Sequence[int],
        confidences: Sequence[float | None],
        n_auto: Sequence[int] | np.ndarray,
        n_bad: Sequence[int] | np.ndarray,
    ) -> PairChecks:
        """From one value per pair in each column (a confidence of None: the pair has none)."""
        return cls(
            np.asarray(pair_ids, np.int64),
            np.asarray([np.nan if c is None else c for c in confidences], np.float64),
            np.asarray(n_auto, np.int64),
            np.asarray(n_bad, np.int64),
        )

    @classmethod
    def from_rows(cls, rows: Iterable[tuple[int, float | None, int, int]]) -> PairChecks:
        """From (pair id, confidence or None, automatic boxes, bad boxes) per pair."""
        columns = [list(c) for c in zip(*rows, strict=True)]
        return cls.of(*(columns or ([], [], [], [])))

    @classmethod
    def empty(cls) -> PairChecks:
        return cls.of([], [], [], [])

    def __len__(self) -> int:
        return int(self.pair_id.size)


def bad_boxes(auto: Sequence[Box], reference: Sequence[Box]) -> int:
    """The automatic boxes with IOU < 0.5 against the reference (unmatched ones count IOU 0)."""
    return sum(1 for m in match_boxes(auto, reference) if m.auto_index is not None and m.iou < BAD_IOU)


def confidence_order(pairs: PairChecks) -> np.ndarray:
    """The pairs' positions in the pair list's confidence order: least first, ties by id, no
    confidence last."""
    missing = np.isnan(pairs.confidence)
    return np.lexsort((pairs.pair_id, np.where(missing, 0.0, pairs.confidence), missing))


def review_curve(pairs: PairChecks, shares: Sequence[float] = REVIEW_SHARES) -> dict[str, Any]:
    """Share of bad boxes met after reviewing each share of pairs, least confident first.

    `points` is the curve ([share of pairs, share of bad boxes] after k pairs), at every k up to
    MAX_CURVE_POINTS points and evenly spread beyond; `at` reads it at `shares`, beside a random
    order's expectation (k of N pairs meet k/N of the bad boxes).
    """
    n_pairs = len(pairs)
    met = np.concatenate([[0], np.cumsum(pairs.n_bad[confidence_order(pairs)])])
    n_bad = int(met[-1])

    def share_met(k: int) -> float | None:
        return round(int(met[k]) / n_bad, 4) if n_bad else None

    at = []
    for share in shares:
        k = min(n_pairs, round(share * n_pairs))
        random_share = round(k / n_pairs, 4) if n_pairs else None  # a random k of N meets k/N on average
        at.append(
            {"pairs_share": share, "pairs": k, "bad_met_share": share_met(k), "random_share": random_share}
        )
    drawn = np.unique(np.linspace(0, n_pairs, min(n_pairs + 1, MAX_CURVE_POINTS)).round().astype(np.int64))
    return {
        "n_pairs": n_pairs,
        "n_auto_boxes": int(pairs.n_auto.sum()),
        "n_bad_boxes": n_bad,
        "bad_iou": BAD_IOU,
        "at": at,
        "points": [[round(int(k) / n_pairs, 4), share_met(int(k))] for k in drawn] if n_pairs else [],
    }
