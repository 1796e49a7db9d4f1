"""The AUV's path: waypoint legs that approach and pass the moorings, flown at about 1 m/s."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.core.sim.config import SimConfig


def rot_z(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_x(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def body_rotation(heading_rad: float, pitch_rad: float, roll_rad: float) -> np.ndarray:
    """World-from-body rotation; body axes are (right, forward, up), heading clockwise from +y (north)."""
    return rot_z(-heading_rad) @ rot_x(pitch_rad) @ rot_y(roll_rad)


@dataclass(frozen=True)
class Leg:
    """One approach towards a mooring: where it starts and when the AUV gets there."""

    mooring: int
    start_xy: np.ndarray
    end_xy: np.ndarray
    t_start_s: float
    t_end_s: float
    same_bearing: bool
    edge: bool


@dataclass
class Pose:
    position: np.ndarray
    rotation: np.ndarray
    heading_rad: float


class Trajectory:
    """Position and attitude of the AUV at any time of the survey (seconds from its start)."""

    def __init__(
        self, config: SimConfig, moorings_xy: np.ndarray, duration_s: float, rng: np.random.Generator
    ):
        self.config = config
        speed = config.auv_speed_mps
        needed_m = speed * (duration_s + 20.0)
        waypoints: list[np.ndarray] = []
        raw_legs: list[tuple[int, np.ndarray, np.ndarray, bool, bool]] = []
        length_m = 0.0
        mooring = int(rng.integers(2))
        previous = None
        while length_m < needed_m or len(raw_legs) < 2:
            heading = rng.uniform(0, 2 * math.pi)
            forward = np.array([math.sin(heading), math.cos(heading)])
            right = np.array([math.cos(heading), -math.sin(heading)])
            edge = bool(rng.random() < config.fov_edge)
            lateral = rng.uniform(1.6, 2.6) if edge else rng.uniform(0.5, 1.4)
            lateral *= rng.choice([-1.0, 1.0])
            start = moorings_xy[mooring] - forward * rng.uniform(5.0, 7.0) + right * lateral
            end = moorings_xy[mooring] - forward * rng.uniform(0.3, 1.2) + right * lateral
            same = bool(rng.random() < config.same_bearing)
            raw_legs.append((mooring, start, end, same, edge))
            if previous is not None:
                length_m += float(np.linalg.norm(start - previous))
            length_m += float(np.linalg.norm(end - start))
            waypoints += [start, end]
            previous = end
            # Mostly alternate between the moorings, sometimes come back for another look.
            mooring = 1 - mooring if rng.random() < 0.75 else mooring
        path = np.array(waypoints)
        for _ in range(3):  # Chaikin corner cutting: smooth turns
            q = 0.75 * path[:-1] + 0.25 * path[1:]
            r = 0.25 * path[:-1] + 0.75 * path[1:]
            path = np.vstack([path[:1], np.column_stack([q, r]).reshape(-1, 2), path[-1:]])
        dense = [path[0]]
        for a, b in zip(path[:-1], path[1:], strict=True):
            n = max(1, int(math.ceil(np.linalg.norm(b - a) / 0.05)))
            dense.extend(a + (b - a) * (i / n) for i in range(1, n + 1))
        self.path_xy = np.array(dense)
        steps = np.linalg.norm(np.diff(self.path_xy, axis=0), axis=1)
        self.arc_m = np.concatenate([[0.0], np.cumsum(steps)])
        tangent = np.gradient(self.path_xy, axis=0)
        self.heading_rad = np.unwrap(np.arctan2(tangent[:, 0], tangent[:, 1]))
        self.speed_phase = rng.uniform(0, 2 * math.pi)
        self.depth_period_s = rng.uniform(30, 60)
        self.depth_phase = rng.uniform(0, 2 * math.pi)
        self.pitch_phase, self.roll_phase = rng.uniform(0, 2 * math.pi, 2)
        # The recording starts partway into the first approach, just before the first object comes into view.
        first_start, first_end = raw_legs[0][1], raw_legs[0][2]
        self.arc_offset_m = max(0.0, float(np.linalg.norm(first_end - first_start)) - rng.uniform(4.0, 5.0))
        self.legs: list[Leg] = []
        for mooring_index, start, end, same, edge in raw_legs:
            t0 = self.time_at_arc(self._arc_near(start))
            t1 = self.time_at_arc(self._arc_near(end))
            self.legs.append(Leg(mooring_index, start, end, t0, t1, same, edge))

    def _arc_near(self, point_xy: np.ndarray) -> float:
        return float(self.arc_m[int(np.argmin(np.linalg.norm(self.path_xy - point_xy, axis=1)))])

    def arc_at(self, t_s: float) -> float:
        """Distance flown by time t; the speed wanders by +-10 % like a real vehicle's."""
        speed = self.config.auv_speed_mps
        period = 25.0
        wobble = 0.1 * speed * period / (2 * math.pi)
        return (
            self.arc_offset_m
            + speed * t_s
            + wobble * (math.sin(2 * math.pi * t_s / period + self.speed_phase) - math.sin(self.speed_phase))
        )

    def time_at_arc(self, arc: float) -> float:
        t = (arc - self.arc_offset_m) / self.config.auv_speed_mps
        for _ in range(6):  # Newton on the gently wobbling speed profile
            t -= (self.arc_at(t) - arc) / self.config.auv_speed_mps
        return t

    def pose(self, t_s: float) -> Pose:
        arc = min(self.arc_at(t_s), float(self.arc_m[-1]))
        x = float(np.interp(arc, self.arc_m, self.path_xy[:, 0]))
        y = float(np.interp(arc, self.arc_m, self.path_xy[:, 1]))
        heading = float(np.interp(arc, self.arc_m, self.heading_rad))
        lo, hi = self.config.auv_depth_m
        depth = lo + (hi - lo) * (
            0.5 + 0.5 * math.sin(2 * math.pi * t_s / self.depth_period_s + self.depth_phase)
        )
        pitch = math.radians(2.0) * math.sin(2 * math.pi * t_s / 7.0 + self.pitch_phase)
        roll = math.radians(1.5) * math.sin(2 * math.pi * t_s / 5.0 + self.roll_phase)
        return Pose(np.array([x, y, -depth]), body_rotation(heading, pitch, roll), heading)

    def leg_at(self, t_s: float) -> int:
        """Index of the leg whose approach comes next (or is under way) at time t."""
        for index, leg in enumerate(self.legs):
            if t_s <= leg.t_end_s:
                return index
        return len(self.legs) - 1
