"""The engine on real recordings (the ARIS and Oculus fixtures), from a band across the middle of
the fan: on the ARIS pings `default` boxes an echo that stands out from the beams beside it, and
the same echo from ping to ping, as a reviewer walking through the pings would see it; where the
Oculus band crosses only seabed it says it is unsure."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from app.core.boxes import iou
from app.core.formats.aris import read_aris
from app.core.formats.base import SonarFrame
from app.core.formats.oculus import iter_raw_messages, parse_simple_ping
from app.core.params import preset
from app.core.transfer import SonarDetection, preprocess, transfer_azimuths


def _oculus_pings(path: Path) -> Iterator[SonarFrame]:
    """The fixture is bare ping messages (no log header), as its README says."""
    with path.open("rb") as fh:
        for offset, message in iter_raw_messages(fh, file=path.name):
            yield parse_simple_ping(message, 0.0, offset=offset)


RECORDINGS = [("aris/sample.aris", read_aris), ("oculus/three_pings_8bit.raw", _oculus_pings)]


def _middle_band(frame: SonarFrame) -> tuple[float, float]:
    lo, hi = float(frame.bearings_deg[0]), float(frame.bearings_deg[-1])
    return lo + 0.4 * (hi - lo), lo + 0.6 * (hi - lo)


def _default_boxes(frames: Iterator[SonarFrame]) -> list[tuple[SonarFrame, SonarDetection]]:
    out = []
    for frame in frames:
        result = transfer_azimuths(
            frame.image, frame.geometry(), [("object", *_middle_band(frame))], preset("default")
        )
        assert len(result.boxes) + len(result.misses) == 1
        for found in result.boxes:
            x0, y0, x1, y1 = found.box.xyxy
            assert 0 <= x0 < x1 <= frame.n_beams and 0 <= y0 < y1 <= frame.n_ranges
            assert 0.0 <= found.confidence <= 1.0
            out.append((frame, found))
    return out


@pytest.mark.fixtures
def test_default_boxes_the_aris_echo_and_the_same_one_from_ping_to_ping(real_fixture) -> None:  # type: ignore[no-untyped-def]
    found = _default_boxes(read_aris(Path(real_fixture("aris/sample.aris"))))
    assert len(found) >= 5
    for frame, detection in found:
        # An echo, not empty water: over the box's near half (its front; the box reaches on over
        # the object's weaker far side) the band is brighter than the beams beside it.
        x0, y0, x1, y1 = (int(v) for v in detection.box.xyxy)
        y1 = y0 + max(1, (y1 - y0) // 2)
        image = frame.image.astype(np.float64)
        width = x1 - x0
        flanks = np.hstack([image[y0:y1, max(0, x0 - width) : x0], image[y0:y1, x1 : x1 + width]])
        assert image[y0:y1, x0:x1].mean() > 1.1 * flanks.mean()
    # The pings follow each other: most boxes are the same echo as the pings' median box.
    boxes = [d.box.xyxy for _, d in found]
    median = tuple(float(v) for v in np.median(np.array(boxes), axis=0))
    same = [iou(b, median) > 0.5 for b in boxes]
    assert sum(same) > len(boxes) / 2, boxes


@pytest.mark.fixtures
def test_default_is_unsure_where_the_oculus_band_crosses_only_seabed(real_fixture) -> None:  # type: ignore[no-untyped-def]
    """The middle of the Oculus fan is lit seabed with no object: whatever box the band gets
    must come with a low confidence, so the review queue puts it first."""
    found = _default_boxes(_oculus_pings(Path(real_fixture("oculus/three_pings_8bit.raw"))))
    assert all(d.confidence < 0.3 for _, d in found), [d.confidence for _, d in found]


@pytest.mark.fixtures
@pytest.mark.parametrize(("relative", "reader"), RECORDINGS, ids=["aris", "oculus"])
def test_paper_gives_every_real_frame_a_box_in_the_frame_or_a_reason(
    real_fixture, relative: str, reader
) -> None:  # type: ignore[no-untyped-def]
    params = preset("paper")
    for frame in reader(Path(real_fixture(relative))):
        geometry = frame.geometry()
        stages = preprocess(frame.image, geometry, params)
        result = transfer_azimuths(
            frame.image, geometry, [("object", *_middle_band(frame))], params, stages=stages
        )
        for found in result.boxes:
            box = found.box
            assert 0 <= box.x0 < box.x1 <= frame.n_beams and 0 <= box.y0 < box.y1 <= frame.n_ranges, box
        assert all(miss.reason for miss in result.misses)
        assert len(result.boxes) + len(result.misses) == 1
