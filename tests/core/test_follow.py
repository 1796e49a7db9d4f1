"""Following a corrected sonar box through the next pings: the box stays on a moving object."""

from __future__ import annotations

import numpy as np
import pytest

from app.core.boxes import iou
from app.core.errors import InputError
from app.core.follow import FollowParams, follow_box
from app.core.geometry import SonarGeometry, bearing_table_deg

ROWS, COLS = 600, 256
GEOMETRY = SonarGeometry(0.0, 20.0, ROWS, bearing_table_deg(90.0, COLS))
SIZE = (14.0, 10.0)  # cols, rows of the object's echo


def frame(rng: np.random.Generator, corner: tuple[float, float] | None) -> np.ndarray:
    """Rayleigh speckle, new every ping, with a textured echo whose top-left corner is at `corner`."""
    image = rng.rayleigh(30.0, (ROWS, COLS))
    if corner is not None:
        x, y = corner
        cols, rows = np.meshgrid(np.arange(COLS) + 0.5, np.arange(ROWS) + 0.5)
        u, v = (cols - x) / SIZE[0], (rows - y) / SIZE[1]
        inside = (u >= 0) & (u < 1) & (v >= 0) & (v < 1)
        # A glint at one end, as a pot's rim gives: the patch has a shape to match, not a flat blob.
        image += inside * (120 + 80 * np.cos(3 * u) * (1 - v)) * rng.rayleigh(1.0, (ROWS, COLS)) ** 0.3
    return np.clip(image, 0, 255).astype(np.uint8)


def path(n: int) -> list[tuple[float, float]]:
    """An object the vehicle closes on and passes: range falls ~8 cm a ping, bearing drifts to port."""
    return [(120.0 - 1.3 * k - 0.05 * k * k, 300.0 - 2.5 * k) for k in range(n)]


def box_at(corner: tuple[float, float]) -> tuple[float, float, float, float]:
    return (corner[0], corner[1], corner[0] + SIZE[0], corner[1] + SIZE[1])


def test_box_follows_a_moving_object_over_the_next_pings() -> None:
    rng = np.random.default_rng(1)
    corners = path(13)
    frames = [frame(rng, c) for c in corners]
    track = follow_box(box_at(corners[0]), frames[0], frames[1:], GEOMETRY)
    assert track.stopped is None
    assert [p.frame for p in track.proposals] == list(range(12))
    for proposal, corner in zip(track.proposals, corners[1:], strict=True):
        assert iou(proposal.box, box_at(corner)) >= 0.7, (proposal, corner)
        assert proposal.score > 0.5
        # The corrected box's size is kept.
        assert proposal.box[2] - proposal.box[0] == pytest.approx(SIZE[0])
        assert proposal.box[3] - proposal.box[1] == pytest.approx(SIZE[1])


def test_track_stops_where_the_object_is_gone_and_says_why() -> None:
    rng = np.random.default_rng(2)
    corners = path(8)
    frames = [frame(rng, c) for c in corners[:5]] + [frame(rng, None) for _ in range(3)]
    track = follow_box(box_at(corners[0]), frames[0], frames[1:], GEOMETRY, FollowParams(min_score=0.5))
    assert len(track.proposals) == 4
    assert track.stopped_frame == 4
    assert track.stopped is not None and "lost" in track.stopped and "min_score" in track.stopped


def test_frames_after_a_lost_match_are_not_read() -> None:
    rng = np.random.default_rng(3)
    start = frame(rng, (100.0, 300.0))
    read: list[int] = []

    def frames():  # type: ignore[no-untyped-def]
        for k in range(10):
            read.append(k)
            yield frame(rng, None)

    track = follow_box(box_at((100.0, 300.0)), start, frames(), GEOMETRY, FollowParams(min_score=0.5))
    assert track.proposals == [] and read == [0]


def test_a_box_outside_the_frame_is_refused_naming_the_box() -> None:
    rng = np.random.default_rng(4)
    image = frame(rng, None)
    with pytest.raises(InputError) as err:
        follow_box((300.0, 10.0, 320.0, 20.0), image, [image], GEOMETRY)
    assert err.value.problems[0].field == "box"
