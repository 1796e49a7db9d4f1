"""Oculus: the real ping messages, and v1 / v2 .oculus logs written from the documented layout."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
import pytest

from app.core.errors import InputError
from app.core.formats import open_sonar_log
from app.core.formats.oculus import iter_raw_messages, parse_simple_ping

from .writers import OculusPing, oculus_ping_message, write_oculus_v1, write_oculus_v2


@pytest.mark.fixtures
def test_real_ping_messages_match_their_readme(real_fixture) -> None:
    path = real_fixture("oculus/three_pings_8bit.raw")
    with path.open("rb") as fh:
        messages = list(iter_raw_messages(fh, file=path.name))
    assert [len(m) for _, m in messages] == [182_016] * 3
    frames = [parse_simple_ping(m, 0.0, offset=off) for off, m in messages]
    assert [f.meta["ping_id"] for f in frames] == [415323, 415324, 415325]
    for frame in frames:
        assert frame.image.shape == (703, 256)
        assert frame.bearings_deg[0] == pytest.approx(-30.0) and frame.bearings_deg[-1] == pytest.approx(30.0)
        assert frame.meta["range_resolution_m"] == 0.0028421889710794315
        assert frame.meta["frequency_hz"] == pytest.approx(2_098_880, abs=1)
        assert frame.meta["master_mode"] == 2 and "row_gains" not in frame.meta
        assert frame.range_max_m == pytest.approx(702.5 * 0.0028421889710794315)
    raw = path.read_bytes()
    np.testing.assert_array_equal(frames[0].image.reshape(-1), np.frombuffer(raw, np.uint8, 703 * 256, 2048))


def _pings(n: int = 4, version: int = 1, wide: bool = False, gains: bool = False) -> list[OculusPing]:
    rng = np.random.default_rng(version)
    n_ranges, n_beams = 90, 48
    # Non-uniform bearings in 0.01 degree steps, as the sonar reports them.
    bearings = np.round(np.degrees(np.arcsin(np.linspace(-0.8, 0.8, n_beams))), 2)
    pings = []
    for i in range(n):
        if wide:
            image = rng.integers(0, 65536, (n_ranges, n_beams), dtype=np.uint16)
        else:
            image = rng.integers(0, 256, (n_ranges, n_beams), dtype=np.uint8)
        row_gains = rng.integers(1, 2**20, n_ranges).astype(np.uint32) if gains else None
        pings.append(
            OculusPing(
                image, bearings, 1.7e9 + i * 0.1, 0.005, ping_id=100 + i, version=version, gains=row_gains
            )
        )
    return pings


def _expected(image: np.ndarray) -> np.ndarray:
    return (image >> 8).astype(np.uint8) if image.dtype == np.uint16 else image


@pytest.mark.parametrize("version", [1, 2])
@pytest.mark.parametrize("wide", [False, True])
@pytest.mark.parametrize("gains", [False, True])
def test_payload_versions_depths_and_gain_words(version: int, wide: bool, gains: bool) -> None:
    (ping,) = _pings(1, version, wide, gains)
    frame = parse_simple_ping(oculus_ping_message(ping), ping.time_s)
    np.testing.assert_array_equal(frame.image, _expected(ping.image))
    np.testing.assert_allclose(frame.bearings_deg, ping.bearings_deg, atol=1e-9)
    assert frame.meta["ping_id"] == ping.ping_id and frame.meta["sample_bits"] == (16 if wide else 8)
    if gains:
        assert frame.meta["row_gains"] == ping.gains.tolist()
    assert frame.range_min_m == pytest.approx(0.0025) and frame.range_max_m == pytest.approx(89.5 * 0.005)


def test_v1_log_with_compressed_and_plain_items_and_stamps(tmp_path: Path) -> None:
    pings = _pings(4, version=2, gains=True)
    log = tmp_path / "run.oculus"
    write_oculus_v1(log, pings, compress=[True, False, True, False], stamps=True)
    frames = list(open_sonar_log(log))
    assert len(frames) == 4
    for ping, frame in zip(pings, frames, strict=True):
        np.testing.assert_array_equal(frame.image, ping.image)
        assert frame.timestamp_s == pytest.approx(ping.time_s, abs=1e-6)  # the 1010 stamp wins
        assert frame.meta["row_gains"] == ping.gains.tolist()


def test_v1_log_truncated_last_item(tmp_path: Path) -> None:
    pings = _pings(3)
    log = tmp_path / "cut.oculus"
    data = write_oculus_v1(log, pings, compress=[False, True, False], truncate_last=300)
    got = []
    with pytest.raises(InputError) as info:
        for frame in open_sonar_log(log):
            got.append(frame)
    assert len(got) == 2
    offset = int(str(info.value).split("[offset ")[1].split("]")[0])
    assert 0 < offset <= len(data) and "cut.oculus" in str(info.value)


def test_v1_corrupt_compressed_payload(tmp_path: Path) -> None:
    pings = _pings(2)
    log = tmp_path / "bad.oculus"
    data = bytearray(write_oculus_v1(log, pings, compress=[False, True]))
    zlib_at = data.rindex(b"\x78\x9c")
    data[zlib_at + 10 : zlib_at + 40] = b"\xff" * 30
    log.write_bytes(bytes(data))
    got = []
    with pytest.raises(InputError, match="corrupt"):
        for frame in open_sonar_log(log):
            got.append(frame)
    assert len(got) == 1


def test_v2_sqlite_log(tmp_path: Path) -> None:
    pings = _pings(3, version=1, wide=True)
    log = tmp_path / "run2.oculus"
    write_oculus_v2(log, pings, compress=[False, True, False])
    frames = list(open_sonar_log(log))
    assert len(frames) == 3
    for ping, frame in zip(pings, frames, strict=True):
        np.testing.assert_array_equal(frame.image, _expected(ping.image))
        assert frame.timestamp_s == pytest.approx(round(ping.time_s * 1000) / 1000)


def test_v2_damaged_database(tmp_path: Path) -> None:
    log = tmp_path / "broken.oculus"
    write_oculus_v2(log, _pings(2))
    data = log.read_bytes()
    log.write_bytes(data[:100] + b"\x00" * 50 + data[150:4096])
    with pytest.raises(InputError, match="broken.oculus"):
        list(open_sonar_log(log))
    assert sqlite3.sqlite_version


def test_message_with_bad_image_size_is_refused() -> None:
    (ping,) = _pings(1)
    message = bytearray(oculus_ping_message(ping))
    message[114:118] = (12345).to_bytes(4, "little")
    with pytest.raises(InputError, match="image size 12345"):
        parse_simple_ping(bytes(message), 0.0)


def test_v1_damaged_ping_message_keeps_the_pings_before(tmp_path: Path) -> None:
    pings = _pings(3)
    log = tmp_path / "badping.oculus"
    data = bytearray(write_oculus_v1(log, pings))
    third = data.rindex(b"\x53\x4f\xd4\x1e")  # 'SO' id + source device of the last ping message
    data[third + 114 : third + 118] = (7).to_bytes(4, "little")  # its image size
    log.write_bytes(bytes(data))
    got = []
    with pytest.raises(InputError, match="2 frame"):
        for frame in open_sonar_log(log):
            got.append(frame)
    assert [f.meta["ping_id"] for f in got] == [100, 101]
