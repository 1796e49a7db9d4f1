"""Gemini .ecd: files written from the documented layout come back exactly."""

from __future__ import annotations

from datetime import datetime
from pathlib import Path

import numpy as np
import pytest

from app.core.errors import InputError
from app.core.formats import open_sonar_log
from app.core.formats.ecd import unpack_zero_runs

from .writers import pack_zero_runs, sine_bearings_deg, write_ecd

T0 = (datetime(2011, 5, 4, 9, 30) - datetime(1980, 1, 1)).total_seconds()


def _frames(n: int = 3) -> list[tuple[np.ndarray, np.ndarray, float]]:
    rng = np.random.default_rng(5)
    bearings = sine_bearings_deg(64, 120.0)
    frames = []
    for i in range(n):
        image = rng.integers(2, 256, (100, 64)).astype(np.uint8)
        image[rng.random(image.shape) < 0.6] = 0  # mostly dark, as sonar is: long zero runs
        image[:40, :] = 0
        frames.append((image, bearings, T0 + i * 0.2))
    return frames


def test_zero_run_code_round_trip() -> None:
    raw = bytes([0] * 600 + [5, 0, 7] + [0] * 255 + [9])
    packed = pack_zero_runs(raw)
    assert len(packed) < len(raw) // 10
    assert unpack_zero_runs(packed, len(raw)) == raw


def test_ecd_round_trip(tmp_path: Path) -> None:
    frames = _frames()
    write_ecd(tmp_path / "old.ecd", frames)
    got = list(open_sonar_log(tmp_path / "old.ecd", timezone="Europe/London"))
    assert len(got) == 3
    for (image, bearings, _), frame in zip(frames, got, strict=True):
        np.testing.assert_array_equal(frame.image, image)
        np.testing.assert_allclose(frame.bearings_deg, bearings, atol=1e-12)
        assert frame.range_max_m == pytest.approx(99 * 1500.0 / (2 * 56_250))
    # 09:30 local in May in London is 08:30 UTC.
    assert got[0].timestamp_s == pytest.approx(
        datetime.fromisoformat("2011-05-04T08:30:00+00:00").timestamp()
    )


def test_truncated_ecd(tmp_path: Path) -> None:
    write_ecd(tmp_path / "cut.ecd", _frames(), truncate_last=400)
    got = []
    with pytest.raises(InputError, match="offset"):
        for frame in open_sonar_log(tmp_path / "cut.ecd"):
            got.append(frame)
    assert len(got) == 2
