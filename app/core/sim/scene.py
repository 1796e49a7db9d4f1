"""The survey scene: two moorings (float, hanging object, seabed weight), divers, seabed, rocks.

World axes: x east, y north, z up; the water surface is z = 0 and the seabed z = -water_depth_m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from app.core.sim.config import SimConfig
from app.core.sim.raycast import Kind, Primitive
from app.core.sim.trajectory import Trajectory, rot_x, rot_y, rot_z

# Labelled objects have ids below CLUTTER_ID; everything else (floats, ropes, weights, rocks) above.
CLUTTER_ID = 100

POT_ALBEDO = (0.62, 0.62, 0.66)
PAN_ALBEDO = (0.78, 0.78, 0.82)
SUIT_ALBEDO = (0.05, 0.05, 0.06)


@dataclass(frozen=True)
class SceneObject:
    """A labelled object at one instant: its class, centre and the primitives it is made of."""

    object_id: int
    label: str
    center: np.ndarray
    parts: tuple[Primitive, ...]


@dataclass(frozen=True)
class Snapshot:
    """Everything in the water at one instant."""

    time_s: float
    objects: tuple[SceneObject, ...]
    primitives: tuple[Primitive, ...]


def _prim(
    kind: Kind,
    center: np.ndarray,
    rotation: np.ndarray,
    size: tuple[float, float, float],
    object_id: int,
    sonar: float,
    specular: float,
    albedo: tuple[float, float, float],
) -> Primitive:
    return Primitive(
        kind,
        np.asarray(center, dtype=np.float64),
        rotation,
        np.asarray(size, dtype=np.float64),  # type: ignore[arg-type]
        object_id,
        sonar,
        specular,
        albedo,
    )


def _rope(top: np.ndarray, bottom: np.ndarray, object_id: int, segment_m: float = 0.3) -> list[Primitive]:
    """A thin mooring line between two points, as short cylinders (small bounds cull well)."""
    axis = top - bottom
    length = float(np.linalg.norm(axis))
    z = axis / max(length, 1e-9)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    rotation = np.column_stack([x, y, z])
    count = max(1, int(math.ceil(length / segment_m)))
    half = length / count / 2
    return [
        _prim(
            "cylinder",
            bottom + axis * ((i + 0.5) / count),
            rotation,
            (0.008, 0.008, half),
            object_id,
            0.01,
            0.0,
            (0.75, 0.7, 0.2),
        )
        for i in range(count)
    ]


def pot(object_id: int, center: np.ndarray, rotation: np.ndarray | None = None) -> SceneObject:
    """The metal stock pot: a closed cylinder 0.4 m across and 0.3 m tall, strong and glinting."""
    rotation = np.eye(3) if rotation is None else rotation
    return SceneObject(
        object_id,
        "pot",
        np.asarray(center, dtype=np.float64),
        (_prim("cylinder", center, rotation, (0.2, 0.2, 0.15), object_id, 1.0, 1.0, POT_ALBEDO),),
    )


def snapshot_of(
    objects: list[SceneObject], extra: list[Primitive] | None = None, time_s: float = 0.0
) -> Snapshot:
    """A scene holding just these objects (for tests and examples)."""
    prims = [p for obj in objects for p in obj.parts] + list(extra or [])
    return Snapshot(time_s, tuple(objects), tuple(prims))


class Scene:
    """The static layout of a survey plus the motion of everything in it."""

    def __init__(self, config: SimConfig, duration_s: float, rng: np.random.Generator):
        self.config = config
        self.seabed_z = -config.water_depth_m
        spacing = rng.uniform(*config.mooring_spacing_m)
        self.moorings_xy = np.array([[0.0, 0.0], [spacing, 0.0]])
        self.mooring_labels = ("pot", "pan")
        self.drops_m = rng.uniform(*config.object_drop_m, size=2)
        self.sway_phase = rng.uniform(0, 2 * math.pi, size=(2, 3))
        self.sway_period_s = rng.uniform(8, 16, size=2)
        self.pan_yaw0 = rng.uniform(0, 2 * math.pi)
        self.trajectory = Trajectory(config, self.moorings_xy, duration_s, rng)
        self._init_divers(rng)
        self._init_seabed(rng)
        self._init_rocks(rng)

    def _init_divers(self, rng: np.random.Generator) -> None:
        config = self.config
        legs = self.trajectory.legs
        self.diver_anchors = np.zeros((config.divers, len(legs), 3))
        self.diver_wander = rng.uniform(0, 2 * math.pi, size=(config.divers, 6))
        self.diver_periods = rng.uniform(15, 40, size=(config.divers, 3))
        self.diver_pose = rng.uniform(0, 2 * math.pi, size=(config.divers, 4))
        for diver in range(config.divers):
            home = diver % 2
            for k, leg in enumerate(legs):
                mooring = self.moorings_xy[leg.mooring]
                if diver == 0 and leg.same_bearing:
                    # On the line of sight through the leg's object, nearer or farther, same depression.
                    view_xy = (
                        leg.end_xy
                        + (leg.start_xy - leg.end_xy) / np.linalg.norm(leg.start_xy - leg.end_xy) * 2.0
                    )
                    los = mooring - view_xy
                    horizontal = float(np.linalg.norm(los))
                    los /= horizontal
                    offset = rng.choice([-1.0, 1.0]) * rng.uniform(0.9, 1.6)
                    offset = max(offset, 0.8 - horizontal)
                    object_depth = self.drops_m[leg.mooring]
                    depth = float(
                        np.clip(
                            object_depth * (horizontal + offset) / horizontal,
                            0.7,
                            config.water_depth_m - 0.45,
                        )
                    )
                    xy = mooring + los * offset
                elif rng.random() < 0.7:
                    # Divers work near the mooring being approached, mostly in front of the vehicle,
                    # off to one side of its track.
                    along = leg.end_xy - leg.start_xy
                    forward = along / np.linalg.norm(along)
                    right = np.array([forward[1], -forward[0]])
                    lateral = float(np.dot(leg.end_xy - mooring, right))
                    side = rng.choice([-1.0, 1.0])
                    xy = (
                        mooring
                        + forward * rng.uniform(-1.5, 1.5)
                        + right * (lateral + side * rng.uniform(1.0, 2.5))
                    )
                    depth = rng.uniform(1.2, config.water_depth_m - 0.6)
                else:
                    angle = rng.uniform(0, 2 * math.pi)
                    xy = self.moorings_xy[home] + rng.uniform(1.0, 3.0) * np.array(
                        [math.cos(angle), math.sin(angle)]
                    )
                    depth = rng.uniform(1.0, config.water_depth_m - 0.6)
                self.diver_anchors[diver, k] = (xy[0], xy[1], -depth)

    def _init_seabed(self, rng: np.random.Generator) -> None:
        """A reflectivity/colour texture: patchy sediment and sand ripples, fixed in the world."""
        self.bed_origin = np.array([-30.0, -30.0])
        self.bed_cell_m = 0.1
        cells = (int(60 / self.bed_cell_m), int((60 + self.moorings_xy[1, 0]) / self.bed_cell_m))
        noise = rng.standard_normal(cells).astype(np.float32)
        patches = cv2.GaussianBlur(noise, (0, 0), 6.0)
        patches = patches / (patches.std() + 1e-9)
        fine = cv2.GaussianBlur(noise[::-1].copy(), (0, 0), 1.2)
        fine = fine / (fine.std() + 1e-9)
        yy, xx = np.mgrid[0 : cells[0], 0 : cells[1]].astype(np.float32) * self.bed_cell_m
        ripple_dir = rng.uniform(0, math.pi)
        ripples = np.sin((xx * math.cos(ripple_dir) + yy * math.sin(ripple_dir)) * 2 * math.pi / 0.6)
        strength = 1.0 + self.config.clutter
        self.bed_texture = np.exp(0.25 * strength * patches + 0.1 * strength * fine + 0.1 * ripples).astype(
            np.float32
        )

    def _init_rocks(self, rng: np.random.Generator) -> None:
        count = int(round(6 + 40 * self.config.clutter))
        self.rocks: list[Primitive] = []
        for index in range(count):
            near = self.moorings_xy[index % 2] + rng.normal(0, 4.0, 2)
            size = rng.uniform(0.06, 0.25) * np.array([rng.uniform(0.8, 1.6), rng.uniform(0.8, 1.6), 0.6])
            center = np.array([near[0], near[1], self.seabed_z + size[2] * 0.5])
            grey = rng.uniform(0.25, 0.45)
            self.rocks.append(
                _prim(
                    "ellipsoid",
                    center,
                    rot_z(rng.uniform(0, 2 * math.pi)),
                    tuple(size),  # type: ignore[arg-type]
                    CLUTTER_ID + 10 + index,
                    rng.uniform(0.03, 0.12) * (1.0 + self.config.clutter),
                    0.1,
                    (grey, grey * 0.95, grey * 0.85),
                )
            )

    def bed_value(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """Seabed texture (mean about 1) at world positions, bilinear between 10 cm cells."""
        shape = np.shape(x_m)
        map_x = ((np.asarray(x_m, dtype=np.float32) - self.bed_origin[0]) / self.bed_cell_m).reshape(-1, 1)
        map_y = ((np.asarray(y_m, dtype=np.float32) - self.bed_origin[1]) / self.bed_cell_m).reshape(-1, 1)
        if map_x.shape[0] > 30000:  # remap maps must stay under 32767 rows
            width = 1024
            pad = (-map_x.shape[0]) % width
            map_x = np.pad(map_x.ravel(), (0, pad)).reshape(-1, width)
            map_y = np.pad(map_y.ravel(), (0, pad)).reshape(-1, width)
        values = cv2.remap(
            self.bed_texture,
            map_x.astype(np.float32),
            map_y.astype(np.float32),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        return values.ravel()[: int(np.prod(shape))].reshape(shape)

    def diver_position(self, diver: int, t_s: float) -> np.ndarray:
        legs = self.trajectory.legs
        k = self.trajectory.leg_at(t_s)
        anchor = self.diver_anchors[diver, k]
        if k > 0:
            # Swim from the previous spot to this leg's spot before the approach starts.
            blend = float(np.clip((t_s - (legs[k].t_start_s - 8.0)) / 6.0, 0.0, 1.0))
            anchor = self.diver_anchors[diver, k - 1] * (1 - blend) + anchor * blend
        phase = self.diver_wander[diver]
        periods = self.diver_periods[diver]
        amplitude = 0.25 if legs[k].same_bearing and diver == 0 else 0.8
        wander = np.array(
            [
                amplitude * math.sin(2 * math.pi * t_s / periods[0] + phase[0]),
                amplitude * math.sin(2 * math.pi * t_s / periods[1] + phase[1]),
                0.25 * math.sin(2 * math.pi * t_s / periods[2] + phase[2]),
            ]
        )
        position = anchor + wander
        position[2] = float(np.clip(position[2], self.seabed_z + 0.45, -0.6))
        return position

    def _diver(self, diver: int, t_s: float) -> SceneObject:
        """A diver as head, torso, tank, legs and fins, in a slowly changing pose."""
        object_id = 2 + diver
        center = self.diver_position(diver, t_s)
        phase = self.diver_pose[diver]
        # Pitch 0 = upright, 90 deg = swimming horizontally; heading turns slowly.
        pitch = math.radians(45 + 45 * math.sin(2 * math.pi * t_s / 23.0 + phase[0]))
        heading = phase[1] + 0.6 * math.sin(2 * math.pi * t_s / 31.0 + phase[2])
        body = rot_z(-heading) @ rot_x(-pitch)
        kick = math.radians(18) * math.sin(2 * math.pi * t_s * 0.8 + phase[3])
        parts: list[Primitive] = []

        def part(
            kind: Kind,
            offset: tuple[float, float, float],
            local_rot: np.ndarray,
            size: tuple[float, float, float],
            sonar: float,
            albedo: tuple[float, float, float],
        ) -> None:
            parts.append(
                _prim(
                    kind,
                    center + body @ np.asarray(offset),
                    body @ local_rot,
                    size,
                    object_id,
                    sonar,
                    0.15,
                    albedo,
                )
            )

        eye = np.eye(3)
        # Acoustically a diver is not weak: gas in the neoprene, the BCD and the lungs and the metal
        # tank contrast strongly with water (the paper sees more signal at the person than at the
        # pot: larger, over more elevations). Per square metre a suit still returns less than metal.
        part("ellipsoid", (0, 0, 0.70), eye, (0.11, 0.12, 0.13), 0.5, SUIT_ALBEDO)
        part("ellipsoid", (0, 0, 0.30), eye, (0.21, 0.13, 0.34), 0.6, SUIT_ALBEDO)
        part("cylinder", (0, -0.19, 0.33), eye, (0.085, 0.085, 0.30), 0.9, (0.85, 0.72, 0.12))
        for side, sign in ((-0.1, 1.0), (0.1, -1.0)):
            leg_rot = rot_x(sign * kick)
            hip = np.array([side, 0.0, -0.02])
            knee = hip + leg_rot @ np.array([0.0, 0.0, -0.42])
            parts.append(
                _prim(
                    "ellipsoid",
                    center + body @ ((hip + knee) / 2),
                    body @ leg_rot,
                    (0.085, 0.085, 0.43),
                    object_id,
                    0.45,
                    0.1,
                    SUIT_ALBEDO,
                )
            )
            fin = knee + leg_rot @ np.array([0.0, 0.0, -0.58])
            parts.append(
                _prim(
                    "box",
                    center + body @ fin,
                    body @ leg_rot,
                    (0.09, 0.015, 0.16),
                    object_id,
                    0.3,
                    0.1,
                    (0.1, 0.12, 0.35),
                )
            )
        return SceneObject(object_id, "person", center, tuple(parts))

    def at(self, t_s: float) -> Snapshot:
        """The scene at time t (seconds since the start of the survey)."""
        objects: list[SceneObject] = []
        clutter: list[Primitive] = []
        for index, (xy, label) in enumerate(zip(self.moorings_xy, self.mooring_labels, strict=True)):
            phase = self.sway_phase[index]
            period = self.sway_period_s[index]
            sway = 0.12 * np.array(
                [
                    math.sin(2 * math.pi * t_s / period + phase[0]),
                    math.sin(2 * math.pi * t_s / (1.3 * period) + phase[1]),
                    0.0,
                ]
            )
            float_center = np.array([xy[0], xy[1], -0.05])
            center = float_center + np.array([0.0, 0.0, -self.drops_m[index]]) + sway
            tilt = rot_x(0.06 * math.sin(2 * math.pi * t_s / period + phase[2])) @ rot_y(
                0.05 * math.cos(2 * math.pi * t_s / period + phase[1])
            )
            if label == "pot":
                parts = pot(index, center, tilt).parts
                top, bottom = center[2] + 0.15, center[2] - 0.15
            else:
                # Hung by its handle: the face is vertical and turns slowly on the line.
                yaw = self.pan_yaw0 + 1.2 * math.sin(2 * math.pi * t_s / 47.0 + phase[0]) + 0.02 * t_s
                hang = tilt @ rot_z(yaw) @ rot_y(-math.pi / 2)
                body_center = center - hang @ np.array([0.10, 0.0, 0.0])
                parts = (
                    _prim("cylinder", body_center, hang, (0.15, 0.15, 0.04), index, 0.42, 0.6, PAN_ALBEDO),
                    _prim(
                        "box",
                        body_center + hang @ np.array([0.25, 0.0, 0.0]),
                        hang,
                        (0.10, 0.02, 0.012),
                        index,
                        0.3,
                        0.3,
                        PAN_ALBEDO,
                    ),
                )
                top, bottom = center[2] + 0.35, center[2] - 0.15
            objects.append(SceneObject(index, label, center, parts))
            anchor = np.array([xy[0] + 0.1, xy[1], self.seabed_z + 0.08])
            clutter += [
                _prim(
                    "ellipsoid",
                    float_center,
                    np.eye(3),
                    (0.16, 0.16, 0.16),
                    CLUTTER_ID + 2 * index,
                    0.6,
                    0.3,
                    (0.95, 0.35, 0.08),
                ),
                *_rope(
                    float_center - np.array([0, 0, 0.16]),
                    np.array([center[0], center[1], top]),
                    CLUTTER_ID + 2 * index,
                ),
                *_rope(
                    np.array([center[0], center[1], bottom]),
                    anchor + np.array([0, 0, 0.08]),
                    CLUTTER_ID + 2 * index,
                ),
                _prim(
                    "box",
                    anchor,
                    rot_z(0.3 * index),
                    (0.14, 0.11, 0.08),
                    CLUTTER_ID + 2 * index + 1,
                    0.35,
                    0.2,
                    (0.3, 0.3, 0.32),
                ),
            ]
        objects += [self._diver(diver, t_s) for diver in range(self.config.divers)]
        primitives = [p for obj in objects for p in obj.parts] + clutter + self.rocks
        return Snapshot(t_s, tuple(objects), tuple(primitives))
