"""Nearest-timestamp pairing of sonar and optical frames."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.core.errors import InputError
from app.core.pairing import pair_by_timestamp


def test_matches_brute_force_on_unsorted_jittered_streams() -> None:
    rng = np.random.default_rng(3)
    optical = np.arange(0, 60, 0.05) + rng.normal(0, 0.002, 1200)  # 20 Hz camera
    sonar = np.cumsum(rng.uniform(1 / 11, 1 / 7.5, 500))  # 7.5-11 Hz sonar
    optical_shuffled = rng.permutation(optical)
    sonar_shuffled = rng.permutation(sonar)
    pairing = pair_by_timestamp(sonar_shuffled, optical_shuffled, max_gap_s=0.05)
    for i, t in enumerate(sonar_shuffled):
        gaps = np.abs(optical_shuffled - t)
        best = int(np.argmin(gaps))
        if gaps[best] <= 0.05:
            assert pairing.optical_index[i] == best
            assert pairing.gap_s[i] == pytest.approx(gaps[best])
        else:
            assert pairing.optical_index[i] == -1
    # Half the optical period bounds the gap; the mean is about a quarter of it.
    assert pairing.mean_gap_s < 0.025
    assert pairing.n_unpaired == int(np.count_nonzero(pairing.optical_index < 0))


def test_a_gap_above_the_limit_leaves_the_sonar_frame_unpaired() -> None:
    pairing = pair_by_timestamp([0.0, 1.0, 2.0], [0.01, 1.2, 2.04], max_gap_s=0.05)
    assert pairing.optical_index.tolist() == [0, -1, 2]
    assert pairing.n_unpaired == 1
    assert pairing.mean_gap_s == pytest.approx(0.025)
    assert math.isnan(pairing.gap_s[1])


def test_a_tie_goes_to_the_earlier_optical_frame() -> None:
    assert pair_by_timestamp([1.0], [1.1, 0.9], max_gap_s=0.5).optical_index.tolist() == [1]


def test_empty_inputs() -> None:
    pairing = pair_by_timestamp([1.0, 2.0], [])
    assert pairing.optical_index.tolist() == [-1, -1] and pairing.n_unpaired == 2
    assert math.isnan(pairing.mean_gap_s)
    assert pair_by_timestamp([], [1.0]).optical_index.size == 0


def test_non_finite_timestamps_are_refused() -> None:
    with pytest.raises(InputError, match="not a finite number"):
        pair_by_timestamp([0.0, float("nan")], [0.0])
    with pytest.raises(InputError):
        pair_by_timestamp([0.0], [0.0], max_gap_s=-1)
