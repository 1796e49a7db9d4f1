"""Sonar geometry: bearing tables, row/column conversions, fan images and boxes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.core.errors import InputError
from app.core.geometry import (
    SonarGeometry,
    SonarSpec,
    bearing_table_deg,
    fan_box_to_polar,
    fan_layout,
    polar_box_to_fan,
    polar_to_fan,
)


def test_sine_table_is_equally_spaced_in_sine_and_matches_the_gemini_formula() -> None:
    table = bearing_table_deg(120, 512, "sine")
    sines = np.sin(np.radians(table))
    assert np.allclose(np.diff(sines), np.diff(sines)[0])
    j = np.arange(512)
    gemini = -np.degrees(np.arcsin(math.sin(math.radians(60)) * (1 - 2 * j / 511)))  # ascending order
    assert np.allclose(table, gemini)
    assert np.diff(table)[256] < np.diff(table)[0]  # denser at the centre


def test_uniform_table() -> None:
    assert bearing_table_deg(90, 5, "uniform").tolist() == [-45.0, -22.5, 0.0, 22.5, 45.0]


def test_row_and_column_conversions_invert_each_other() -> None:
    geometry = SonarGeometry(1.0, 21.0, 1001, bearing_table_deg(90, 256))
    xs = np.linspace(0, 256, 37)
    assert np.allclose(geometry.x_at_bearing(geometry.bearing_deg_at(xs)), xs)
    ys = np.linspace(0, 1001, 41)
    assert np.allclose(geometry.y_at_range(geometry.range_m_at(ys)), ys)
    assert float(geometry.range_m_at(0.5)) == pytest.approx(1.0)
    assert float(geometry.range_m_at(1000.5)) == pytest.approx(21.0)
    assert float(geometry.bearing_deg_at(0.5)) == pytest.approx(-45.0)


def test_fan_image_puts_a_polar_pixel_at_its_range_and_bearing() -> None:
    geometry = SonarGeometry(0.0, 10.0, 200, bearing_table_deg(90, 64, "sine"))
    polar = np.zeros(geometry.shape, np.uint8)
    polar[150, 48] = 255
    fan = polar_to_fan(polar, geometry, nearest=True)
    v, u = np.argwhere(fan == 255).mean(axis=0)
    layout = fan_layout(geometry)
    x_m, y_m = layout.to_m(np.array(u + 0.5), np.array(v + 0.5))
    range_m = float(np.hypot(x_m, y_m))
    bearing = math.degrees(math.atan2(float(x_m), float(y_m)))
    assert range_m == pytest.approx(float(geometry.range_m_at(150.5)), abs=0.1)
    assert bearing == pytest.approx(float(geometry.bearing_deg_at(48.5)), abs=1.5)


def test_polar_box_to_fan_encloses_the_remapped_mask() -> None:
    geometry = SonarGeometry(0.0, 10.0, 200, bearing_table_deg(90, 64, "sine"))
    rng = np.random.default_rng(1)
    for _ in range(20):
        x0, y0 = int(rng.integers(0, 50)), int(rng.integers(20, 170))
        box = (float(x0), float(y0), float(x0 + rng.integers(3, 14)), float(y0 + rng.integers(3, 30)))
        mask = np.zeros(geometry.shape, np.uint8)
        mask[int(box[1]) : int(box[3]), int(box[0]) : int(box[2])] = 255
        fan = polar_to_fan(mask, geometry, nearest=True)
        ys, xs = np.nonzero(fan)
        u0, v0, u1, v1 = polar_box_to_fan(box, geometry)
        assert u0 <= xs.min() + 1.5 and xs.max() + 1 <= u1 + 1.5
        assert v0 <= ys.min() + 1.5 and ys.max() + 1 <= v1 + 1.5
        back = fan_box_to_polar((u0, v0, u1, v1), geometry)
        assert back[0] <= box[0] + 0.5 and back[2] >= box[2] - 0.5


def test_sonar_json_errors_name_the_field() -> None:
    with pytest.raises(InputError) as info:
        SonarSpec.from_json({"range_max_m": 20, "fov_deg": 90, "n_beams": "many"}, file="sonar.json")
    assert info.value.problems[0].field == "n_beams"
    with pytest.raises(InputError, match="ascending"):
        SonarSpec.from_json({"range_max_m": 20, "bearings_deg": [1, 0, 2]})
    spec = SonarSpec.from_json({"range_max_m": 20, "fov_deg": 90, "n_beams": 16, "yaw_offset_deg": 2.5})
    assert spec.geometry(100).yaw_offset_deg == 2.5 and spec.n_beams == 16
