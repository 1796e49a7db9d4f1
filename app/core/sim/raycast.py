"""Vectorised first-hit ray casting against analytic primitives (boxes, cylinders, ellipsoids, planes).

Rays come as grids ``(rows, cols, 3)`` of unit directions from one origin, so a primitive's
footprint is a rectangle of the grid and only those rays are tested.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

Kind = Literal["box", "cylinder", "ellipsoid"]
EPS = 1e-6


@dataclass(frozen=True)
class Primitive:
    """A solid in world coordinates: ``rotation`` maps local axes to world axes."""

    kind: Kind
    center: np.ndarray
    rotation: np.ndarray
    size: np.ndarray  # box: half extents; cylinder: (radius, radius, half height); ellipsoid: semi-axes
    object_id: int
    sonar_reflectivity: float
    specular: float
    albedo: tuple[float, float, float]

    @property
    def bounding_radius(self) -> float:
        if self.kind == "ellipsoid":
            return float(np.max(self.size))
        if self.kind == "cylinder":
            return float(np.hypot(self.size[0], self.size[2]))
        return float(np.linalg.norm(self.size))

    def corners(self) -> np.ndarray:
        """27 points of a 3x3x3 lattice over the local bounding box, in world coordinates."""
        grid = np.array(np.meshgrid([-1.0, 0.0, 1.0], [-1.0, 0.0, 1.0], [-1.0, 0.0, 1.0])).reshape(3, -1).T
        return self.center + (grid * self.size) @ self.rotation.T


def _ellipsoid(o: np.ndarray, d: np.ndarray, size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    oa = o / size
    da = d / size
    a = np.einsum("...i,...i->...", da, da)
    b = 2.0 * np.einsum("...i,...i->...", oa, da)
    c = np.einsum("...i,...i->...", oa, oa) - 1.0
    disc = b * b - 4 * a * c
    with np.errstate(invalid="ignore"):
        t = (-b - np.sqrt(disc)) / (2 * a)
    t = np.where((disc >= 0) & (t > EPS), t, np.inf)
    p = o + d * np.where(np.isfinite(t), t, 0.0)[..., None]
    return t, p / (size * size)


def _box(o: np.ndarray, d: np.ndarray, size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / np.where(np.abs(d) < 1e-12, 1e-12, d)
        t1 = (-size - o) * inv
        t2 = (size - o) * inv
    t_near = np.minimum(t1, t2)
    t_far = np.maximum(t1, t2)
    t_enter = t_near.max(axis=-1)
    t_exit = t_far.min(axis=-1)
    t = np.where((t_exit >= t_enter) & (t_enter > EPS), t_enter, np.inf)
    axis = t_near.argmax(axis=-1)
    normal = np.zeros_like(o)
    sign = -np.sign(np.take_along_axis(d, axis[..., None], axis=-1))[..., 0]
    np.put_along_axis(normal, axis[..., None], sign[..., None], axis=-1)
    return t, normal


def _cylinder(o: np.ndarray, d: np.ndarray, size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    radius, half_h = size[0], size[2]
    a = d[..., 0] ** 2 + d[..., 1] ** 2
    b = 2 * (o[..., 0] * d[..., 0] + o[..., 1] * d[..., 1])
    c = o[..., 0] ** 2 + o[..., 1] ** 2 - radius * radius
    disc = b * b - 4 * a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        t_side = (-b - np.sqrt(disc)) / (2 * a)
        z_side = o[..., 2] + t_side * d[..., 2]
        t_side = np.where((disc >= 0) & (t_side > EPS) & (np.abs(z_side) <= half_h), t_side, np.inf)
        dz = np.where(np.abs(d[..., 2]) < 1e-12, 1e-12, d[..., 2])
        t_cap = np.where(dz < 0, (half_h - o[..., 2]) / dz, (-half_h - o[..., 2]) / dz)
    xc = o[..., 0] + t_cap * d[..., 0]
    yc = o[..., 1] + t_cap * d[..., 1]
    t_cap = np.where((t_cap > EPS) & (xc * xc + yc * yc <= radius * radius), t_cap, np.inf)
    use_cap = t_cap < t_side
    t = np.where(use_cap, t_cap, t_side)
    p = o + d * np.where(np.isfinite(t), t, 0.0)[..., None]
    normal = np.stack([p[..., 0], p[..., 1], np.zeros_like(p[..., 0])], axis=-1) / radius
    cap_normal = np.zeros_like(normal)
    cap_normal[..., 2] = -np.sign(dz)
    normal = np.where(use_cap[..., None], cap_normal, normal)
    return t, normal


_SHAPES = {"ellipsoid": _ellipsoid, "box": _box, "cylinder": _cylinder}


def intersect(prim: Primitive, origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance to the first hit (inf for a miss) and the world-space unit normal there."""
    rotation = prim.rotation.astype(dirs.dtype)
    o_local = ((origin - prim.center) @ prim.rotation).astype(dirs.dtype)
    d_local = dirs @ rotation
    o_local = np.broadcast_to(o_local, d_local.shape)
    t, n_local = _SHAPES[prim.kind](o_local, d_local, prim.size.astype(dirs.dtype))
    normal = n_local @ rotation.T
    normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-12)
    return t, normal


@dataclass
class Hits:
    """First hit per ray: distance, object id (-1 seabed, -2 surface, -3 nothing) and normal."""

    t: np.ndarray
    object_id: np.ndarray
    normal: np.ndarray
    prim_index: np.ndarray


def cast(
    origin: np.ndarray,
    dirs: np.ndarray,
    prims: list[Primitive],
    windows: list[tuple[int, int, int, int] | None],
    *,
    seabed_z: float,
    surface_z: float = 0.0,
) -> Hits:
    """First hit of every ray in the grid ``dirs`` against the seabed, the surface and the primitives."""
    rows, cols = dirs.shape[:2]
    dz = dirs[..., 2]
    with np.errstate(divide="ignore"):
        t_bed = np.where(dz < -1e-9, (seabed_z - origin[2]) / dz, np.inf)
        t_surf = np.where(dz > 1e-9, (surface_z - origin[2]) / dz, np.inf)
    t = np.minimum(t_bed, t_surf)
    object_id = np.where(t_bed <= t_surf, -1, -2).astype(np.int32)
    object_id[~np.isfinite(t)] = -3
    normal = np.zeros((rows, cols, 3), dtype=dirs.dtype)
    normal[..., 2] = np.where(object_id == -1, 1.0, -1.0)
    prim_index = np.full((rows, cols), -1, dtype=np.int32)
    for index, (prim, window) in enumerate(zip(prims, windows, strict=True)):
        if window is None:
            continue
        r0, r1, c0, c1 = window
        if r1 <= r0 or c1 <= c0:
            continue
        t_prim, n_prim = intersect(prim, origin, dirs[r0:r1, c0:c1])
        sub_t = t[r0:r1, c0:c1]
        closer = t_prim < sub_t
        if not closer.any():
            continue
        sub_t[closer] = t_prim[closer]
        object_id[r0:r1, c0:c1][closer] = prim.object_id
        prim_index[r0:r1, c0:c1][closer] = index
        normal[r0:r1, c0:c1][closer] = n_prim[closer]
    return Hits(t, object_id, normal, prim_index)


@dataclass(frozen=True)
class CoarseGrid:
    """Every ``step``-th ray of a ray grid, to find quickly which part of the grid a primitive can touch."""

    dirs: np.ndarray
    step: int
    margin_rad: float
    shape: tuple[int, int]

    @classmethod
    def of(cls, dirs: np.ndarray, step: int) -> CoarseGrid:
        coarse = np.ascontiguousarray(dirs[::step, ::step]).astype(np.float64)
        # Widest angle between neighbouring coarse rays: a sphere narrower than that cannot slip between them.
        gaps = [
            np.einsum("...i,...i->...", coarse[1:, :], coarse[:-1, :]),
            np.einsum("...i,...i->...", coarse[:, 1:], coarse[:, :-1]),
        ]
        cos_min = min(float(g.min()) for g in gaps if g.size)
        return cls(coarse, step, float(np.arccos(np.clip(cos_min, -1, 1))), dirs.shape[:2])

    def window(
        self, origin: np.ndarray, rotation: np.ndarray, prim: Primitive
    ) -> tuple[int, int, int, int] | None:
        """Grid rows and columns (of the full grid) whose rays can hit the primitive's bounding sphere."""
        offset = (prim.center - origin) @ rotation
        distance = float(np.linalg.norm(offset))
        radius = prim.bounding_radius
        if distance <= radius:
            return (0, self.shape[0], 0, self.shape[1])
        cos_angle = self.dirs @ (offset / distance)
        reach = math.asin(radius / distance) + self.margin_rad
        near = cos_angle >= math.cos(min(reach, math.pi))
        if not near.any():
            return None
        rows = np.flatnonzero(near.any(axis=1))
        cols = np.flatnonzero(near.any(axis=0))
        r0 = max((int(rows[0]) - 1) * self.step, 0)
        r1 = min((int(rows[-1]) + 1) * self.step + 1, self.shape[0])
        c0 = max((int(cols[0]) - 1) * self.step, 0)
        c1 = min((int(cols[-1]) + 1) * self.step + 1, self.shape[1])
        return (r0, r1, c0, c1)
