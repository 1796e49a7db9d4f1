"""Seeded train/val(/test) split grouped by time, so neighbouring frames stay on one side.

Frames are sorted by timestamp and cut into groups wherever two neighbours are at least
``group_gap_s`` apart. A continuous recording would otherwise be one group, so a group is
also cut into pieces of at most ``max_group_s`` seconds, and the longest groups are halved in
time when there are fewer than ``min_groups`` of them; only those cuts can put two
neighbouring frames on different sides, and the report counts them. Whole groups are then
shuffled with the seed and dealt, one at a time, to the split that is furthest below its
target share of frames.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from app.core.errors import InputError


@dataclass(frozen=True)
class SplitResult:
    """Split name of each input index, and how the groups were formed."""

    assignment: list[str]
    n_groups: int
    n_forced_cuts: int

    def indices(self, name: str) -> list[int]:
        return [i for i, s in enumerate(self.assignment) if s == name]

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for s in self.assignment:
            out[s] = out.get(s, 0) + 1
        return out


def time_groups(
    timestamps_s: Sequence[float], group_gap_s: float = 2.0, max_group_s: float = 30.0, min_groups: int = 10
) -> tuple[list[list[int]], int]:
    """Indices grouped by time (see module doc); returns (groups, number of forced cuts)."""
    if group_gap_s < 0 or not math.isfinite(group_gap_s):
        raise InputError(f"group_gap_s must be a finite number >= 0, got {group_gap_s}", field="group_gap_s")
    if not max_group_s > 0:
        raise InputError(f"max_group_s must be > 0, got {max_group_s}", field="max_group_s")
    ts = np.asarray(timestamps_s, dtype=np.float64)
    if ts.size and not np.all(np.isfinite(ts)):
        raise InputError("every frame needs a finite timestamp to be split by time", field="timestamp")
    order = np.argsort(ts, kind="stable")
    groups: list[list[int]] = []
    forced = 0
    start_t = -math.inf
    prev_t = -math.inf
    for i in order.tolist():
        t = float(ts[i])
        if not groups or t - prev_t >= group_gap_s:
            groups.append([i])
            start_t = t
        elif t - start_t >= max_group_s:
            groups.append([i])
            start_t = t
            forced += 1
        else:
            groups[-1].append(i)
        prev_t = t
    # Too few groups to split well (a short recording): halve the longest group in time until
    # there are twice the minimum, so the shares come out close to the fractions asked for.
    # Each halving is a forced cut between two neighbouring frames.
    target = 2 * min_groups if len(groups) < min_groups else 0
    while len(groups) < target:
        spans = [ts[g[-1]] - ts[g[0]] if len(g) > 1 else -1.0 for g in groups]
        k = int(np.argmax(spans))
        if spans[k] <= 0:
            break
        g = groups[k]
        middle = (ts[g[0]] + ts[g[-1]]) / 2
        cut = next(j for j in range(1, len(g)) if ts[g[j]] >= middle)
        groups[k : k + 1] = [g[:cut], g[cut:]]
        forced += 1
    return groups, forced


def split_by_time(
    timestamps_s: Sequence[float],
    fractions: Sequence[float] = (0.75, 0.25),
    names: Sequence[str] = ("train", "val"),
    *,
    seed: int = 0,
    group_gap_s: float = 2.0,
    max_group_s: float = 30.0,
    min_groups: int = 10,
) -> SplitResult:
    """Assign each frame to one of ``names`` in about the given fractions, whole groups at a time.

    With at least two groups every split with a positive fraction gets at least one group
    (Ultralytics refuses an empty ``val``).
    """
    if len(fractions) != len(names):
        raise InputError(f"{len(fractions)} fractions for {len(names)} split names", field="split")
    frac = np.asarray(fractions, dtype=np.float64)
    if frac.size == 0 or not np.all(np.isfinite(frac)) or np.any(frac < 0) or frac.sum() <= 0:
        raise InputError(
            f"split fractions must be >= 0 and sum to more than 0, got {list(fractions)}", field="split"
        )
    frac = frac / frac.sum()
    groups, forced = time_groups(timestamps_s, group_gap_s, max_group_s, min_groups)
    n = sum(len(g) for g in groups)
    assignment = [""] * n
    rng = np.random.default_rng(seed)
    perm = rng.permutation(len(groups)).tolist()
    counts = np.zeros(frac.size)
    # Seed each wanted split with one group first, smallest share first, so none stays empty.
    wanted = [k for k in np.argsort(frac, kind="stable").tolist() if frac[k] > 0]
    queue = list(perm)
    if len(groups) >= len(wanted):
        for k in wanted:
            g = queue.pop(0)
            counts[k] += len(groups[g])
            for i in groups[g]:
                assignment[i] = names[k]
    for g in queue:
        deficit = frac * max(n, 1) - counts
        deficit[frac == 0] = -math.inf
        k = int(np.argmax(deficit))
        counts[k] += len(groups[g])
        for i in groups[g]:
            assignment[i] = names[k]
    return SplitResult(assignment, len(groups), forced)
