"""Typed results of the transfer: a found box (with its confidence) or a miss with its reason."""

from __future__ import annotations

from dataclasses import dataclass, field

from app.core.boxes import Box
from app.core.preprocess import Stages

Edges = tuple[int, int, int, int]  # x0, y0, x1, y1 in integer pixel edges


@dataclass
class SonarDetection:
    """A sonar box found for one optical box (or azimuth interval).

    ``confidence`` in [0, 1]: how clearly the chosen echo stood out from its background, times how
    far the runner-up candidate was behind it (1 when there was none); see docs/engine.md.
    """

    box: Box
    optical_index: int
    col_range: tuple[float, float]
    range_m: tuple[float, float]
    bearing_deg: tuple[float, float]
    confidence: float

    def as_dict(self) -> dict[str, object]:
        out = self.box.as_dict()
        out.update(
            optical_index=self.optical_index,
            col_range=list(self.col_range),
            range_m=list(self.range_m),
            bearing_deg=list(self.bearing_deg),
            confidence=round(self.confidence, 4),
        )
        return out


@dataclass
class Miss:
    """An optical box for which no sonar box was found, and why."""

    optical_index: int
    label: str
    reason: str
    col_range: tuple[float, float] | None

    def as_dict(self) -> dict[str, object]:
        return {
            "optical_index": self.optical_index,
            "class": self.label,
            "reason": self.reason,
            "col_range": list(self.col_range) if self.col_range is not None else None,
        }


@dataclass
class TransferResult:
    boxes: list[SonarDetection]
    misses: list[Miss]
    bands: list[tuple[float, float]]  # per optical box (or azimuth), the sonar column band searched
    stages: Stages

    def as_dict(self) -> dict[str, object]:
        return {
            "boxes": [b.as_dict() for b in self.boxes],
            "misses": [m.as_dict() for m in self.misses],
            "bands": [list(b) for b in self.bands],
        }


@dataclass
class Candidate:
    """One echo that may be the object: its box, its score (for ranking), its contrast in [0, 1) and
    its detection statistic (see find.py)."""

    score: float
    box: Edges
    contrast: float
    echo_sigma: float = 0.0  # the detection statistic: the echo's summed contrast, in sigmas of such a sum
    echo_rows: tuple[int, int] | None = None  # the echo's own rows, where the box reaches farther
    dark: bool = False  # a dark shape on a lit floor (darker than its flanks), not a bright echo


@dataclass
class Search:
    """What a range finder returns for one band: candidates best first, or none and the reason."""

    candidates: list[Candidate] = field(default_factory=list)
    reason: str = ""

    @property
    def found(self) -> bool:
        return bool(self.candidates)

    @classmethod
    def miss(cls, reason: str) -> Search:
        return cls([], reason)
