"""Gemini .glf: files written from the documented layout must come back exactly."""

from __future__ import annotations

import zipfile
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest

from app.core.errors import InputError
from app.core.formats import open_sonar_log
from app.core.formats.glf import glf_time_to_utc, read_glf, resolve_timezone

from .writers import GlfPing, glf_image_record, sine_bearings_deg, sonar_like_image, write_glf

# 2024-07-01 12:00:00 local, in seconds since 1980-01-01.
T0_1980 = (datetime(2024, 7, 1, 12, 0, 0) - datetime(1980, 1, 1)).total_seconds()


def _pings(n: int = 4, n_ranges: int = 120, n_beams: int = 64) -> list[GlfPing]:
    bearings = sine_bearings_deg(n_beams, 120.0)
    pings = []
    for i in range(n):
        pings.append(
            GlfPing(
                sonar_like_image(n_ranges, n_beams, seed=i),
                bearings,
                T0_1980 + i / 10,
                gain_percent=40 + i,
                compression=i % 2,
                start_range=0,
            )
        )
    return pings


def test_glf_round_trip_recovers_images_bearings_ranges_and_time(tmp_path: Path) -> None:
    pings = _pings()
    log = tmp_path / "survey.glf"
    write_glf(log, pings)
    frames = list(open_sonar_log(log, timezone="Europe/London"))
    assert len(frames) == len(pings)
    for ping, frame in zip(pings, frames, strict=True):
        np.testing.assert_array_equal(frame.image, ping.image)
        np.testing.assert_allclose(frame.bearings_deg, ping.bearings_deg, atol=1e-12)
        assert frame.image.dtype == np.uint8 and frame.image.flags.c_contiguous
        metres_per_line = ping.sos_m_s / (2 * ping.modulation_frequency_hz)
        assert frame.range_min_m == 0.0
        assert frame.range_max_m == pytest.approx((ping.image.shape[0] - 1) * metres_per_line)
        assert frame.meta["max_range_m"] == pytest.approx(ping.end_range * metres_per_line)
        assert frame.meta["sound_speed_m_s"] == ping.sos_m_s
        assert frame.meta["gain_percent"] == ping.gain_percent
        assert frame.meta["model"] == "Gemini 720is"
    # Europe/London is UTC+1 in July: 12:00 local is 11:00 UTC.
    expected = datetime(2024, 7, 1, 11, 0, 0, tzinfo=UTC).timestamp()
    assert frames[0].timestamp_s == pytest.approx(expected)
    assert frames[3].timestamp_s - frames[0].timestamp_s == pytest.approx(0.3)


def test_non_uniform_bearings_are_read_from_the_file_not_assumed(tmp_path: Path) -> None:
    ping = _pings(1)[0]
    ping.bearings_deg = np.sort(np.random.default_rng(3).uniform(-45, 45, ping.image.shape[1]))
    write_glf(tmp_path / "a.glf", [ping])
    (frame,) = read_glf(tmp_path / "a.glf")
    np.testing.assert_allclose(frame.bearings_deg, ping.bearings_deg, atol=1e-12)
    spacing = np.diff(frame.bearings_deg)
    assert spacing.max() > 2 * spacing.min()


def test_old_image_versions_without_compression_field(tmp_path: Path) -> None:
    pings = _pings(2)
    for ping in pings:
        ping.image_version = 1
    write_glf(tmp_path / "old.glf", pings)
    frames = list(read_glf(tmp_path / "old.glf"))
    for ping, frame in zip(pings, frames, strict=True):
        np.testing.assert_array_equal(frame.image, ping.image)


def test_bare_dat_stream_and_start_range(tmp_path: Path) -> None:
    pings = _pings(2)
    pings[1].start_range = 30
    write_glf(tmp_path / "raw.dat", pings, as_zip=False)
    frames = list(open_sonar_log(tmp_path / "raw.dat"))
    assert len(frames) == 2
    metres_per_line = pings[1].sos_m_s / (2 * pings[1].modulation_frequency_hz)
    assert frames[1].range_min_m == pytest.approx(30 * metres_per_line)


def test_truncated_last_record_yields_earlier_frames_then_names_offset(tmp_path: Path) -> None:
    pings = _pings(3)
    dat = write_glf(tmp_path / "cut.glf", pings, truncate_last=500)
    got = []
    with pytest.raises(InputError) as info:
        for frame in read_glf(tmp_path / "cut.glf"):
            got.append(frame)
    assert len(got) == 2
    message = str(info.value)
    assert "cut.glf" in message and "offset" in message and "2 frame(s)" in message
    offset = int(message.split("[offset ")[1].split("]")[0])
    assert 0 < offset <= len(dat)


def test_zip_cut_short_without_central_directory(tmp_path: Path) -> None:
    pings = _pings(3, n_ranges=200)
    log = tmp_path / "whole.glf"
    write_glf(log, pings, status_every=0)
    data = log.read_bytes()
    cut = tmp_path / "cut.glf"
    cut.write_bytes(data[: int(len(data) * 0.8)])
    with pytest.raises(zipfile.BadZipFile):
        zipfile.ZipFile(cut)
    got = []
    with pytest.raises(InputError, match="offset"):
        for frame in read_glf(cut):
            got.append(frame)
    assert 1 <= len(got) < 3
    np.testing.assert_array_equal(got[0].image, pings[0].image)


def test_corrupt_record_signature_is_reported_not_crashed(tmp_path: Path) -> None:
    pings = _pings(2)
    dat = bytearray(write_glf(tmp_path / "x.dat", pings, as_zip=False, status_every=0))
    second = len(glf_image_record(pings[0]))
    assert dat[second : second + 1] == b"*"
    dat[second + 23] = 0x00
    bad = tmp_path / "bad.dat"
    bad.write_bytes(bytes(dat))
    got = []
    with pytest.raises(InputError, match=f"offset {second}"):
        for frame in read_glf(bad):
            got.append(frame)
    assert len(got) == 1


def test_garbage_is_refused_clearly(tmp_path: Path) -> None:
    junk = tmp_path / "junk.glf"
    junk.write_bytes(b"hello, not a sonar log")
    with pytest.raises(InputError, match="junk.glf"):
        list(open_sonar_log(junk))


def test_timezone_conversion_and_bad_zone() -> None:
    winter = (datetime(2024, 1, 15, 8, 0) - datetime(1980, 1, 1)).total_seconds()
    utc = datetime(2024, 1, 15, 8, 0, tzinfo=UTC).timestamp()
    assert glf_time_to_utc(winter, resolve_timezone(None)) == pytest.approx(utc)
    assert glf_time_to_utc(winter, resolve_timezone("America/New_York")) == pytest.approx(utc + 5 * 3600)
    with pytest.raises(InputError, match="time zone"):
        resolve_timezone("Mars/Olympus")
