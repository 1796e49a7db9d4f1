"""Least confident first: share of bad automatic boxes met against share of pairs reviewed.

Usage: python benchmarks/bench_confidence.py BUNDLE [BUNDLE ...] [--preset default] [--workers 2] [--json]

Each bundle (from `knots simulate`, with truth/sonar) is auto-labelled by the engine; its pairs are
then ordered as the pair list's `order=confidence` orders them and reviewed from the least
confident. A bad box is an automatic box with IOU < 0.5 against the truth box it matches (or none).
Prints, per survey and pooled, the share of bad boxes met after reviewing 5, 10, 20, 30 and 50 %
of the pairs, and a random order's expectation; beside the app's pair score (the product of its
box confidences) it prints the other aggregations tried, so the choice can be checked.
Example bundles: `knots simulate /tmp/s1 --pairs 200 --seed 1` (also --seed 2, 3, and
`--seed 4 --beams 256 --fov-deg 120 --range-max-m 15` for another sonar).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.core.bundle import load_bundle  # noqa: E402
from app.core.params import preset  # noqa: E402
from app.core.transfer import PairResult, label_bundle  # noqa: E402
from app.services.boxes import pair_confidence  # noqa: E402
from app.services.confidence import REVIEW_SHARES, PairChecks, bad_boxes, review_curve  # noqa: E402

# Pair scores from a pair's transfer result: the app's, and the alternatives it was compared with.
AGGREGATIONS: dict[str, Callable[[PairResult], float | None]] = {
    "product (app)": lambda r: pair_confidence(r.boxes),
    "product, a miss counts 0": lambda r: 0.0 if r.misses else pair_confidence(r.boxes),
    "least box confidence": lambda r: min((d.confidence for d in r.boxes), default=None),
    "mean": lambda r: statistics.fmean(d.confidence for d in r.boxes) if r.boxes else None,
    # Not a confidence in [0, 1]: the expected number of bad boxes, most first.
    "expected bad boxes": lambda r: -sum(1.0 - d.confidence for d in r.boxes) if r.boxes else None,
}


def survey_pairs(path: Path, preset_name: str, workers: int) -> tuple[str, list[tuple[PairResult, int]]]:
    """Every paired frame's transfer result and its number of bad automatic boxes against the truth."""
    bundle = load_bundle(path, check_images=False)
    out = []
    for result in label_bundle(bundle, preset(preset_name), workers=workers):
        if result.optical_index < 0:
            continue
        truth = bundle.truth_sonar_boxes(bundle.sonar_frames[result.sonar_index])
        if truth is None:
            raise SystemExit(f"{path}: no truth/sonar labels; use a bundle from `knots simulate`")
        out.append((result, bad_boxes([d.box for d in result.boxes], truth)))
    return path.name, out


def curve(pairs: list[tuple[PairResult, int]], score: Callable[[PairResult], float | None]) -> dict[str, Any]:
    return review_curve(
        PairChecks.from_rows((r.sonar_index, score(r), len(r.boxes), n_bad) for r, n_bad in pairs),
        REVIEW_SHARES,
    )


def ceiling(pairs: list[tuple[PairResult, int]]) -> dict[str, Any]:
    """The best any order can do: pairs with the most bad boxes first (a score of -n_bad)."""
    return review_curve(
        PairChecks.from_rows((r.sonar_index, -float(n_bad), len(r.boxes), n_bad) for r, n_bad in pairs),
        REVIEW_SHARES,
    )


def pooled_at(per: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """Each survey reviewed on its own, the bad boxes met and the bad boxes summed over surveys."""
    pooled = []
    for i, share in enumerate(REVIEW_SHARES):
        met = sum((c["at"][i]["bad_met_share"] or 0) * c["n_bad_boxes"] for c in per.values())
        bad = sum(c["n_bad_boxes"] for c in per.values())
        pooled.append({"pairs_share": share, "bad_met_share": round(met / bad, 4) if bad else None})
    return pooled


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bundles", nargs="+", type=Path)
    parser.add_argument("--preset", default="default", choices=["default", "paper"])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    surveys = [survey_pairs(p, args.preset, args.workers) for p in args.bundles]
    report: dict[str, Any] = {"preset": args.preset, "shares": list(REVIEW_SHARES), "aggregations": {}}
    for name, score in AGGREGATIONS.items():
        per = {survey: curve(pairs, score) for survey, pairs in surveys}
        pooled = pooled_at(per)
        report["aggregations"][name] = {"surveys": per, "pooled": pooled}
    report["ceiling"] = pooled_at(
        {survey: ceiling(pairs) for survey, pairs in surveys}
    )
    all_pairs = [n_bad for _, pairs in surveys for _, n_bad in pairs]
    report["pairs_with_bad_share"] = round(sum(1 for n in all_pairs if n) / max(1, len(all_pairs)), 4)
    if args.json:
        for agg in report["aggregations"].values():
            for c in agg["surveys"].values():
                c.pop("points")
        print(json.dumps(report, indent=2))
        return
    header = "".join(f"{int(s * 100):>7d}%" for s in REVIEW_SHARES)
    print(f"preset {args.preset}: share of bad boxes (IOU < 0.5 against truth) met, by share of pairs "
          "reviewed")
    for name, agg in report["aggregations"].items():
        print(f"\npair score: {name}")
        print(f"{'survey':<24}{'pairs':>6}{'auto':>6}{'bad':>5} {header}")
        for survey, c in agg["surveys"].items():
            cells = "".join(f"{(a['bad_met_share'] or 0) * 100:>7.1f}%" for a in c["at"])
            print(f"{survey:<24}{c['n_pairs']:>6}{c['n_auto_boxes']:>6}{c['n_bad_boxes']:>5} {cells}")
        cells = "".join(f"{(a['bad_met_share'] or 0) * 100:>7.1f}%" for a in agg["pooled"])
        print(f"{'pooled':<41} {cells}")
    first = next(iter(report["aggregations"]["product (app)"]["surveys"].values()))
    cells = "".join(f"{(a['random_share'] or 0) * 100:>7.1f}%" for a in first["at"])
    print(f"\n{'random order (expected)':<41} {cells}")
    cells = "".join(f"{(a['bad_met_share'] or 0) * 100:>7.1f}%" for a in report["ceiling"])
    print(f"{'ceiling (most bad boxes first)':<41} {cells}")
    print(f"pairs with a bad box: {report['pairs_with_bad_share'] * 100:.1f}% of the pairs")


if __name__ == "__main__":
    main()
