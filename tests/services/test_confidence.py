"""The confidence curve: least confident first, and drawn from a bounded number of exact points."""

from __future__ import annotations

from app.services.confidence import MAX_CURVE_POINTS, PairChecks, review_curve


def test_review_order_is_least_confident_first_ties_by_id_and_no_confidence_last() -> None:
    checks = PairChecks.from_rows([(5, None, 1, 1), (3, 0.9, 1, 0), (4, 0.2, 1, 1), (2, 0.2, 1, 0)])
    curve = review_curve(checks)
    # Order 2 (0.2), 4 (0.2), 3 (0.9), 5 (none): the bad boxes are met at the 2nd and the 4th pair.
    assert curve["points"] == [[0.0, 0.0], [0.25, 0.0], [0.5, 0.5], [0.75, 0.5], [1.0, 1.0]]
    assert (curve["n_pairs"], curve["n_auto_boxes"], curve["n_bad_boxes"]) == (4, 4, 2)


def test_a_long_curve_is_drawn_from_a_bounded_number_of_its_own_points() -> None:
    n = 20_000
    # Every tenth pair holds a bad box, and the least confident are the bad ones.
    checks = PairChecks.from_rows((i, (0.1 if i % 10 == 0 else 0.9), 1, int(i % 10 == 0)) for i in range(n))
    curve = review_curve(checks)
    points = curve["points"]
    assert len(points) == MAX_CURVE_POINTS
    assert points[0] == [0.0, 0.0] and points[-1] == [1.0, 1.0]
    assert all(a[0] < b[0] for a, b in zip(points, points[1:], strict=False))
    # Each drawn point is the curve's own value there: every bad pair first, so 10 % meets all of them.
    assert all(y == round(min(1.0, x * 10), 4) or abs(y - min(1.0, x * 10)) < 1e-3 for x, y in points)
    assert [a["bad_met_share"] for a in curve["at"] if a["pairs_share"] == 0.1] == [1.0]


def test_no_pairs_give_an_empty_curve() -> None:
    for checks in (PairChecks.from_rows([]), PairChecks.concat([])):  # no survey at all: the latter
        curve = review_curve(checks)
        assert curve["points"] == [] and curve["n_pairs"] == 0 and curve["n_bad_boxes"] == 0
