"""ARIS .aris: the real Sound Metrics sample with the values its README gives."""

from __future__ import annotations

import csv
import struct
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest

from app.core.errors import InputError
from app.core.formats import open_sonar_log
from app.core.formats.aris import bearings_deg_for, read_aris
from app.core.formats.aris_beams import BEAM_CENTRES_DEG

pytestmark = pytest.mark.fixtures


def test_real_aris_sample_matches_its_readme(real_fixture) -> None:
    path = real_fixture("aris/sample.aris")
    frames = list(open_sonar_log(path))
    assert len(frames) == 6
    first = frames[0]
    assert first.image.shape == (2000, 48) and first.image.dtype == np.uint8
    assert first.meta["model"] == "ARIS 1200" and first.meta["large_lens"] is True
    assert first.meta["ping_mode"] == 1
    assert first.meta["sound_speed_m_s"] == pytest.approx(1435.93, abs=0.01)
    # Range window 3.298 - 23.401 m; rows are sample positions, the last one a sample short of the end.
    assert first.meta["window_start_m"] == pytest.approx(3.298, abs=0.001)
    assert first.meta["window_end_m"] == pytest.approx(23.401, abs=0.001)
    assert first.range_min_m == pytest.approx(3.298, abs=0.001)
    assert first.range_max_m == pytest.approx(23.401 - 14e-6 * 1435.93 / 2, abs=0.001)
    when = datetime.fromtimestamp(first.timestamp_s, UTC)
    assert when.isoformat(timespec="microseconds") == "2013-06-14T08:21:19.122519+00:00"
    gaps = np.diff([f.timestamp_s for f in frames])
    assert np.allclose(gaps, 0.153, atol=0.002)
    # Bearings ascend port to starboard: -7.339 ... +7.339 (telephoto 48-beam table).
    assert first.bearings_deg[0] == pytest.approx(-7.339) and first.bearings_deg[-1] == pytest.approx(7.339)
    assert np.all(np.diff(first.bearings_deg) > 0)


def test_real_aris_columns_are_the_beams_reversed(real_fixture) -> None:
    path = real_fixture("aris/sample.aris")
    raw = path.read_bytes()
    samples = np.frombuffer(raw, dtype=np.uint8, count=2000 * 48, offset=2048).reshape(2000, 48)
    (first,) = list(open_sonar_log(path))[:1]
    # Beam 0 is the right-most beam, so it becomes the last (starboard) column.
    np.testing.assert_array_equal(first.image[:, -1], samples[:, 0])
    np.testing.assert_array_equal(first.image, samples[:, ::-1])


def test_embedded_beam_tables_match_the_sdk_csvs(real_fixture) -> None:
    folder = real_fixture("aris/beam_widths")
    for csv_path in sorted(folder.glob("*.csv")):
        with csv_path.open() as fh:
            centres = [float(row["center_deg"]) for row in csv.DictReader(fh)]
        assert BEAM_CENTRES_DEG[csv_path.stem.replace("BeamWidths_", "")] == tuple(centres)
    bearings = bearings_deg_for(96, False)
    assert bearings is not None and bearings.size == 96 and np.all(np.diff(bearings) > 0)


def test_truncated_aris_yields_whole_frames_then_names_offset(real_fixture, tmp_path: Path) -> None:
    data = real_fixture("aris/sample.aris").read_bytes()
    frame_bytes = 1024 + 48 * 2000
    cut = tmp_path / "cut.aris"
    cut.write_bytes(data[: 1024 + 3 * frame_bytes + 5000])
    got = []
    with pytest.raises(InputError) as info:
        for frame in read_aris(cut):
            got.append(frame)
    assert len(got) == 3
    assert f"offset {1024 + 3 * frame_bytes + 1024}" in str(info.value)


def test_unknown_ping_mode_is_reported(real_fixture, tmp_path: Path) -> None:
    data = bytearray(real_fixture("aris/sample.aris").read_bytes())
    frame_bytes = 1024 + 48 * 2000
    struct.pack_into("<I", data, 1024 + frame_bytes + 436, 99)
    bad = tmp_path / "bad.aris"
    bad.write_bytes(bytes(data))
    with pytest.raises(InputError, match="PingMode 99"):
        list(read_aris(bad))
