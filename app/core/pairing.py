"""Pair each sonar frame with the optical frame nearest in time (paper II.A)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from app.core.errors import InputError


@dataclass
class Pairing:
    """Per sonar frame (in the order given): the paired optical index, -1 when unpaired, and the gap."""

    optical_index: np.ndarray
    gap_s: np.ndarray  # |t_sonar - t_optical|; NaN when unpaired
    mean_gap_s: float  # over paired frames; NaN when none paired
    n_unpaired: int

    @property
    def n_paired(self) -> int:
        return int(self.optical_index.size - self.n_unpaired)


def pair_by_timestamp(
    sonar_s: Sequence[float], optical_s: Sequence[float], max_gap_s: float = 0.05
) -> Pairing:
    """Nearest optical timestamp for every sonar timestamp by a sorted merge (O((n + m) log m)).

    Inputs need not be sorted. On a tie the earlier optical frame wins. A sonar frame whose nearest
    optical frame is more than ``max_gap_s`` away stays unpaired.
    """
    sonar = np.asarray(sonar_s, dtype=np.float64).ravel()
    optical = np.asarray(optical_s, dtype=np.float64).ravel()
    if not math.isfinite(max_gap_s) or max_gap_s < 0:
        raise InputError(f"max_gap_s must be a non-negative number, got {max_gap_s}", field="max_gap_s")
    for name, values in (("sonar", sonar), ("optical", optical)):
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise InputError(
                f"{name} timestamp #{int(bad[0])} is not a finite number", field=f"{name}_timestamp"
            )
    index = np.full(sonar.size, -1, dtype=np.int64)
    gap = np.full(sonar.size, np.nan)
    if sonar.size == 0 or optical.size == 0:
        return Pairing(index, gap, math.nan, int(sonar.size))
    order = np.argsort(optical, kind="stable")
    sorted_t = optical[order]
    right = np.searchsorted(sorted_t, sonar, side="left")
    left = np.clip(right - 1, 0, sorted_t.size - 1)
    right = np.clip(right, 0, sorted_t.size - 1)
    gap_left = np.abs(sonar - sorted_t[left])
    gap_right = np.abs(sorted_t[right] - sonar)
    take_right = gap_right < gap_left
    nearest = np.where(take_right, right, left)
    nearest_gap = np.where(take_right, gap_right, gap_left)
    ok = nearest_gap <= max_gap_s
    index[ok] = order[nearest[ok]]
    gap[ok] = nearest_gap[ok]
    mean_gap = float(gap[ok].mean()) if ok.any() else math.nan
    return Pairing(index, gap, mean_gap, int(np.count_nonzero(~ok)))
