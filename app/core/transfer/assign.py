"""One echo per object: optical boxes whose bands overlap are decided together."""

from __future__ import annotations

import itertools
import math

from app.core.transfer.band import Request, bands_overlap
from app.core.transfer.find import MAX_RANKED
from app.core.transfer.results import Edges, Search

# Two echo boxes are one echo when the smaller lies this much inside the other.
_SAME_ECHO_OVERLAP = 0.5
# How much a choice that gives two optical boxes the same echo counts against an assignment.
_SAME_ECHO_PENALTY = 0.3
_MAX_JOINT_REQUESTS = 6


def assign(requests: list[Request], searches: list[Search]) -> list[int]:
    """Per request, which of its ranked candidates to keep (0: its best).

    Each object the camera shows has its own echo, so among requests with overlapping bands the
    assignment with the best product of scores (each relative to that box's own best) wins, and one
    that hands two boxes the same echo counts only as a last resort (a duplicate detection).
    """
    chosen = [0] * len(requests)
    ranked = {i: s.candidates[:MAX_RANKED] for i, s in enumerate(searches) if s.found}
    seen: set[int] = set()
    for start in ranked:
        if start in seen or not requests[start].shared:
            continue
        group, stack = [], [start]
        while stack:  # the requests linked to this one through overlapping bands
            i = stack.pop()
            if i in seen:
                continue
            seen.add(i)
            group.append(i)
            stack += [j for j in ranked if j not in seen and bands_overlap(requests[i], requests[j])]
        if len(group) < 2 or len(group) > _MAX_JOINT_REQUESTS:
            continue
        best_value, best_pick = -math.inf, None
        for pick in itertools.product(*(range(len(ranked[i])) for i in group)):
            value = 0.0
            for k, (i, choice) in enumerate(zip(group, pick, strict=True)):
                candidate = ranked[i][choice]
                value += math.log(max(candidate.score, 1e-12) / max(ranked[i][0].score, 1e-12))
                for j, other in zip(group[:k], pick[:k], strict=True):
                    if overlap(candidate.box, ranked[j][other].box) > _SAME_ECHO_OVERLAP:
                        value += math.log(_SAME_ECHO_PENALTY)
            if value > best_value:
                best_value, best_pick = value, pick
        if best_pick is not None:
            for i, choice in zip(group, best_pick, strict=True):
                chosen[i] = choice
    return chosen


def overlap(a: Edges, b: Edges) -> float:
    """The share of the smaller box that lies inside the other one."""
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    if w <= 0 or h <= 0:
        return 0.0
    return w * h / min((a[2] - a[0]) * (a[3] - a[1]), (b[2] - b[0]) * (b[3] - b[1]))
