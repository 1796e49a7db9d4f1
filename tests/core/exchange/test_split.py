"""The time-grouped, seeded train/val split."""

from __future__ import annotations

import numpy as np
import pytest

from app.core.errors import InputError
from app.core.exchange import split_by_time, time_groups


def test_natural_gaps_are_never_cut_when_there_are_enough() -> None:
    t = np.concatenate([np.arange(40) * 0.1 + k * 60.0 for k in range(12)])  # 12 passes, 4 s each
    groups, forced = time_groups(t, group_gap_s=2.0)
    assert forced == 0 and len(groups) == 12
    result = split_by_time(t, seed=5)
    for k in range(12):
        assert len({result.assignment[i] for i in range(k * 40, (k + 1) * 40)}) == 1
    assert result.counts() == {"train": 360, "val": 120}


def test_a_continuous_recording_is_cut_and_the_cuts_are_counted() -> None:
    t = np.arange(600) * 0.1  # one minute without gaps
    result = split_by_time(t, seed=0)
    assert result.n_groups == 20 and result.n_forced_cuts == 19
    assert result.counts()["val"] == pytest.approx(150, abs=30)
    # each side is made of contiguous runs: neighbours differ only at the 19 cuts
    changes = sum(1 for a, b in zip(result.assignment, result.assignment[1:], strict=False) if a != b)
    assert changes <= 19


def test_seeded_three_way_split() -> None:
    t = np.concatenate([np.arange(10) * 0.1 + k * 30.0 for k in range(30)])
    a = split_by_time(t, (0.6, 0.2, 0.2), ("train", "val", "test"), seed=1)
    b = split_by_time(t, (0.6, 0.2, 0.2), ("train", "val", "test"), seed=1)
    c = split_by_time(t, (0.6, 0.2, 0.2), ("train", "val", "test"), seed=2)
    assert a.assignment == b.assignment != c.assignment
    assert a.counts() == {"train": 180, "val": 60, "test": 60}


def test_bad_parameters() -> None:
    with pytest.raises(InputError, match="fractions"):
        split_by_time([0.0, 1.0], (1.0, -1.0))
    with pytest.raises(InputError, match="finite timestamp"):
        split_by_time([0.0, float("nan")])
