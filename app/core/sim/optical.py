"""Optical image formation: shaded shapes over seabed and water column, attenuation, backscatter, lens."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from app.core.optics import CameraModel
from app.core.sim.config import SimConfig
from app.core.sim.raycast import CoarseGrid, cast
from app.core.sim.scene import CLUTTER_ID, Snapshot
from app.core.sim.sensors import SensorPose, camera_rays

BedValue = Callable[[np.ndarray, np.ndarray], np.ndarray]

# RGB. Red is absorbed by the water itself; turbidity (particles) attenuates all colours.
WATER_RGB = np.array([0.06, 0.30, 0.30])
ABSORPTION_RGB = np.array([0.40, 0.07, 0.05])
SCATTER_RGB = np.array([1.0, 0.9, 1.05])
SAND_RGB = np.array([0.58, 0.52, 0.38])
SURFACE_RGB = np.array([0.55, 0.85, 0.85])


@dataclass(frozen=True)
class OpticalView:
    """Where a labelled object shows in the raw frame."""

    object_id: int
    box: tuple[float, float, float, float]
    pixels: int
    transmittance: float
    touches_border: bool


def attenuation_rgb(turbidity: float) -> np.ndarray:
    """Beam attenuation per metre for R, G, B."""
    return ABSORPTION_RGB + turbidity * SCATTER_RGB


@lru_cache(maxsize=4)
def _coarse(camera: CameraModel) -> CoarseGrid:
    return CoarseGrid.of(camera_rays(camera), 8)


@lru_cache(maxsize=4)
def _vignette(camera: CameraModel) -> np.ndarray:
    v, u = np.ogrid[0 : camera.height, 0 : camera.width]
    r2 = ((u - camera.cx) / camera.fx) ** 2 + ((v - camera.cy) / camera.fy) ** 2
    return (1.9 / (1.0 + 0.25 * r2)).astype(np.float32)[..., None]


@lru_cache(maxsize=4)
def _noise_field(camera: CameraModel) -> np.ndarray:
    """Sensor noise twice the frame size; each frame takes a randomly shifted window of it."""
    rng = np.random.default_rng([camera.width, camera.height, 2203])
    return rng.standard_normal((2 * camera.height, 2 * camera.width, 3), dtype=np.float32) * 0.012


def render_optical(
    snapshot: Snapshot,
    pose: SensorPose,
    camera: CameraModel,
    config: SimConfig,
    rng: np.random.Generator,
    bed_value: BedValue,
    turbidity: float | None = None,
) -> tuple[np.ndarray, list[OpticalView]]:
    """Render one raw (distorted) BGR frame and where each labelled object appears in it."""
    turbidity = config.turbidity if turbidity is None else turbidity
    rays = camera_rays(camera) @ pose.rotation.T.astype(np.float32)
    prims = list(snapshot.primitives)
    coarse = _coarse(camera)
    windows = [coarse.window(pose.origin, pose.rotation, p) for p in prims]
    hits = cast(pose.origin, rays, prims, windows, seabed_z=-config.water_depth_m)
    t = np.minimum(hits.t, 200.0).astype(np.float32)
    height, width = t.shape

    # Material per pixel: 0 open water, 1 surface, 2 seabed, 3 + k primitive k. Colours are BGR from here on.
    material = np.where(hits.prim_index >= 0, hits.prim_index + 3, 0).astype(np.int32)
    material[hits.object_id == -2] = 1
    bed = hits.object_id == -1
    material[bed] = 2
    lut = np.array([WATER_RGB, SURFACE_RGB, SAND_RGB] + [p.albedo for p in prims], dtype=np.float32)[:, ::-1]
    albedo = lut[material]
    bed_x = pose.origin[0] + rays[..., 0] * t
    bed_y = pose.origin[1] + rays[..., 1] * t
    texture = np.sqrt(np.clip(bed_value(bed_x, bed_y), 0.09, 4.0))
    albedo *= np.where(bed, texture, 1.0).astype(np.float32)[..., None]

    # Daylight from above, dimmer with depth; a little specular sheen on metal.
    depth_m = np.clip(-(pose.origin[2] + rays[..., 2] * t), 0.0, None)
    light_att = 0.12 + 0.35 * turbidity
    shade = (0.35 + 0.65 * np.clip(hits.normal[..., 2], 0.0, 1.0)).astype(np.float32)
    shade *= cv2.exp(-light_att * depth_m)
    shade[material == 1] = 1.0
    radiance = albedo * shade[..., None]
    on_prim = hits.prim_index >= 0
    if on_prim.any():
        specular = np.array([p.specular for p in prims], dtype=np.float32)[hits.prim_index[on_prim]]
        half = np.array([0.0, 0.0, 1.0], dtype=np.float32) - rays[on_prim]
        half /= np.linalg.norm(half, axis=-1, keepdims=True)
        gloss = np.clip(np.einsum("ij,ij->i", hits.normal[on_prim], half), 0.0, 1.0) ** 24
        radiance[on_prim] += (0.5 * specular * gloss * shade[on_prim])[:, None]

    transmittance = cv2.exp(t[..., None] * -attenuation_rgb(turbidity)[::-1].astype(np.float32))
    ambient = (
        WATER_RGB[::-1] * np.exp(-light_att * max(-pose.origin[2], 0.0)) * (1.0 + 0.6 * min(turbidity, 2.0))
    ).astype(np.float32)
    colour = radiance - ambient
    colour *= transmittance
    colour += ambient
    # Lens vignetting and sensor noise (a shifted slice of a fixed noise field), then display gamma.
    colour *= _vignette(camera)
    noise = _noise_field(camera)
    dy, dx = int(rng.integers(height)), int(rng.integers(width))
    colour += noise[dy : dy + height, dx : dx + width]
    cv2.max(colour, 0.0, dst=colour)
    cv2.pow(colour, 1 / 2.2, dst=colour)
    image = cv2.convertScaleAbs(colour.reshape(height, width * 3), alpha=255.0).reshape(height, width, 3)

    views: list[OpticalView] = []
    transmit_green = transmittance[..., 1]  # green is the middle channel in BGR too
    for obj in snapshot.objects:
        if obj.object_id >= CLUTTER_ID:
            continue
        mask = hits.object_id == obj.object_id
        if not mask.any():
            continue
        count = int(mask.sum())
        rows = np.flatnonzero(mask.any(axis=1))
        cols = np.flatnonzero(mask.any(axis=0))
        box = (float(cols[0]), float(rows[0]), float(cols[-1] + 1), float(rows[-1] + 1))
        border = cols[0] == 0 or rows[0] == 0 or cols[-1] == width - 1 or rows[-1] == height - 1
        views.append(OpticalView(obj.object_id, box, count, float(transmit_green[mask].mean()), bool(border)))
    return image, views


def encode_image(image: np.ndarray, fmt: str) -> bytes:
    if fmt == "jpg":
        ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])
    else:
        ok, data = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise RuntimeError("image encoding failed")
    return data.tobytes()
