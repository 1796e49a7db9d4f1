"""Damaged files of every binary format: frames before the damage, then an InputError; nothing else."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from app.core.errors import InputError
from app.core.formats import open_sonar_log

from .writers import (
    GlfPing,
    OculusPing,
    sine_bearings_deg,
    sonar_like_image,
    write_ecd,
    write_glf,
    write_oculus_v1,
)


def _glf(path: Path) -> None:
    bearings = sine_bearings_deg(32)
    write_glf(path, [GlfPing(sonar_like_image(60, 32, seed=i), bearings, 1e9 + i) for i in range(3)])


def _dat(path: Path) -> None:
    bearings = sine_bearings_deg(32)
    pings = [
        GlfPing(sonar_like_image(60, 32, seed=i), bearings, 1e9 + i, compression=i % 2) for i in range(3)
    ]
    write_glf(path, pings, as_zip=False)


def _ecd(path: Path) -> None:
    rng = np.random.default_rng(1)
    frames = []
    for i in range(3):
        image = rng.integers(2, 256, (50, 32)).astype(np.uint8)
        image[rng.random(image.shape) < 0.5] = 0
        frames.append((image, sine_bearings_deg(32), 1e9 + i))
    write_ecd(path, frames)


def _oculus(path: Path) -> None:
    rng = np.random.default_rng(0)
    bearings = np.round(np.linspace(-20, 20, 16), 2)
    pings = [
        OculusPing(rng.integers(0, 255, (30, 16), dtype=np.uint8), bearings, 1e9 + i, gains=np.arange(30) + 1)
        for i in range(3)
    ]
    write_oculus_v1(path, pings, compress=[True, False, True])


def _aris(path: Path) -> None:
    header = bytearray(1024)
    header[0:4] = b"DDF\x05"
    frames = []
    for i in range(3):
        frame = bytearray(1024)
        for off, fmt, value in (
            (436, "<I", 1),
            (452, "<I", 10),
            (464, "<f", 1480.0),
            (468, "<I", 50),
            (476, "<I", 1000),
            (516, "<I", 1),
            (4, "<Q", 10**15 + i),
        ):
            frame[off : off + np.dtype(fmt).itemsize] = np.array([value], dtype=fmt).tobytes()
        frames.append(
            bytes(frame) + bytes(np.random.default_rng(i).integers(0, 255, 48 * 50, dtype=np.uint8))
        )
    path.write_bytes(bytes(header) + b"".join(frames))


@pytest.mark.parametrize(
    ("name", "make"),
    [("a.glf", _glf), ("a.dat", _dat), ("a.oculus", _oculus), ("a.aris", _aris), ("a.ecd", _ecd)],
)
def test_random_damage_never_crashes_or_hangs(tmp_path: Path, name: str, make) -> None:
    good = tmp_path / name
    make(good)
    data = good.read_bytes()
    n_good = len(list(open_sonar_log(good)))
    assert n_good == 3
    rng = np.random.default_rng(7)
    bad = tmp_path / ("bad" + good.suffix)
    for trial in range(60):
        damaged = bytearray(data)
        if trial % 3 == 0:
            damaged = damaged[: int(rng.integers(1, len(data)))]
        else:
            for _ in range(int(rng.integers(1, 6))):
                at = int(rng.integers(0, len(damaged)))
                damaged[at] = int(rng.integers(0, 256))
        bad.write_bytes(bytes(damaged))
        frames = 0
        try:
            for frame in open_sonar_log(bad):
                assert frame.image.dtype == np.uint8 and frame.image.ndim == 2
                frames += 1
        except InputError as exc:
            assert bad.name in str(exc) or "offset" in str(exc)
        assert frames <= n_good + 1
