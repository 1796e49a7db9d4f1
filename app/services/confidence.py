"""The review order by confidence, measured: share of bad automatic boxes met against share of pairs reviewed.

A bad box is an automatic sonar box whose IOU with its matched reference box (truth, or a reviewer's
manual box) is below 0.5, or that matches none. Pairs are reviewed least confident first, as the
pair list's `order=confidence` walks them (ties by pair id, pairs without a confidence last).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

from app.core.boxes import Box
from app.core.metrics import match_boxes

BAD_IOU = 0.5
REVIEW_SHARES = (0.05, 0.10, 0.20, 0.30, 0.50)


class PairCheck(NamedTuple):
    """One pair as the curve sees it: its id, its confidence and how many automatic boxes are bad
    (a tuple: the dashboard makes one per reference pair, 20 000 at a time)."""

    pair_id: int
    confidence: float | None
    n_auto: int
    n_bad: int


def bad_boxes(auto: Sequence[Box], reference: Sequence[Box]) -> int:
    """The automatic boxes with IOU < 0.5 against the reference (unmatched ones count IOU 0)."""
    return sum(1 for m in match_boxes(auto, reference) if m.auto_index is not None and m.iou < BAD_IOU)


def confidence_order(pairs: Sequence[PairCheck]) -> list[PairCheck]:
    """The pairs in the pair list's confidence order: least first, ties by id, no confidence last."""
    return sorted(pairs, key=lambda p: (p.confidence is None, p.confidence or 0.0, p.pair_id))


def review_curve(pairs: Sequence[PairCheck], shares: Sequence[float] = REVIEW_SHARES) -> dict[str, Any]:
    """Share of bad boxes met after reviewing each share of pairs, least confident first.

    `points` is the whole curve (one point per pair reviewed, [share of pairs, share of bad boxes]);
    `at` reads it at `shares`, beside a random order's expectation (k of N pairs meet k/N of the bad boxes).
    """
    ordered = confidence_order(pairs)
    n_pairs, n_bad = len(ordered), sum(p.n_bad for p in ordered)
    met = [0]
    for pair in ordered:
        met.append(met[-1] + pair.n_bad)

    def share_met(k: int) -> float | None:
        return round(met[k] / n_bad, 4) if n_bad else None

    at = []
    for share in shares:
        k = min(n_pairs, round(share * n_pairs))
        random_share = round(k / n_pairs, 4) if n_pairs else None  # a random k of N meets k/N on average
        at.append(
            {"pairs_share": share, "pairs": k, "bad_met_share": share_met(k), "random_share": random_share}
        )
    return {
        "n_pairs": n_pairs,
        "n_auto_boxes": sum(p.n_auto for p in ordered),
        "n_bad_boxes": n_bad,
        "bad_iou": BAD_IOU,
        "at": at,
        "points": [[round(k / n_pairs, 4), share_met(k)] for k in range(n_pairs + 1)] if n_pairs else [],
    }
