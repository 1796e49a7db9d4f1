"""Parameter presets and overrides."""

from __future__ import annotations

import pytest

from app.core.errors import InputError
from app.core.params import TransferParams, preset


def test_paper_preset_keeps_every_value_the_paper_gives() -> None:
    paper = preset("paper")
    assert paper.brightness_gain == 0.5 and paper.contrast_gain == 0.5
    assert paper.background_range_m == 0.4
    assert paper.row_sigma == 11.0
    assert paper.pixel_sigma == 1.5
    assert paper.closing_px == 18 and paper.closing_range_m is None and paper.closing_bearing_deg is None
    assert paper.min_run_rows == 6 and paper.min_run_m is None
    assert paper.outside_px == 10 and paper.outside_deg is None and paper.outside_row_fraction == 0.0
    assert paper.mapping == "linear"
    assert paper.cluster_choice == "nearest"
    assert paper.binarisation == "paper" and paper.range_method == "clusters"
    assert paper.box_rows == "component" and paper.merge_gap_m is None and paper.trim_bearing_deg is None


def test_default_preset_uses_physical_units_geometric_mapping_and_size_prior() -> None:
    default = preset("default")
    assert default.mapping == "geometric"
    assert default.cluster_choice == "range_prior"
    assert default.class_sizes_m == {"pot": 0.4, "pan": 0.5, "person": 1.7}
    assert default.closing_range_m is not None and default.closing_bearing_deg is not None
    assert default.min_run_m is not None and default.outside_deg is not None


def test_physical_sizes_resolve_to_pixels_per_grid() -> None:
    default = preset("default")
    coarse = default.closing_kernel(range_step_m=0.04, beam_step_deg=0.5)
    fine = default.closing_kernel(range_step_m=0.01, beam_step_deg=0.125)
    assert fine[0] == pytest.approx(4 * coarse[0], abs=1)
    assert fine[1] == pytest.approx(4 * coarse[1], abs=1)
    assert preset("paper").closing_kernel(0.04, 0.5) == (18, 18)


def test_overrides_parse_values_by_type() -> None:
    params = preset("paper").with_overrides(
        {
            "row_sigma": "9",
            "mapping": "geometric",
            "closing_range_m": "0.3",
            "diffusion_iterations": "3",
            "trim_bearing_deg": "none",
            "class_sizes_m": '{"pot": 0.45}',
        }
    )
    assert params.row_sigma == 9.0 and isinstance(params.row_sigma, float)
    assert params.mapping == "geometric"
    assert params.closing_range_m == 0.3
    assert params.diffusion_iterations == 3
    assert params.trim_bearing_deg is None
    assert params.class_sizes_m == {"pot": 0.45}
    assert preset("paper").row_sigma == 11.0  # presets are not changed


@pytest.mark.parametrize(
    ("name", "value", "needle"),
    [
        ("row_sigmas", "3", "unknown parameter"),
        ("mapping", "polar", "must be one of"),
        ("diffusion_iterations", "2.5", "integer"),
        ("row_sigma", "abc", "finite number"),
        ("diffusion_step", "0.5", "unstable"),
        ("closing_px", "0", "at least 1"),
        ("merge_gap_by_class_m", '{"pot": -0.1}', "non-negative metres"),
        ("blob_spill_factor", "1.5", "must be in [0, 1)"),
        ("prior_nearest_within_m", "-0.5", "must not be negative"),
    ],
)
def test_bad_override_names_the_parameter(name: str, value: str, needle: str) -> None:
    with pytest.raises(InputError) as info:
        preset("default").with_overrides({name: value})
    problem = info.value.problems[0]
    assert problem.field == name
    assert needle in problem.message


def test_dict_round_trip() -> None:
    params = preset("default").with_overrides({"row_sigma": "7"})
    assert TransferParams.from_dict(params.to_dict()) == params


def test_unknown_preset_is_an_input_error() -> None:
    with pytest.raises(InputError, match="unknown preset"):
        preset("fast")


def test_the_range_join_gap_is_per_class_where_given() -> None:
    params = preset("default")
    assert params.merge_gap("person") == pytest.approx(0.3)
    assert params.merge_gap("pot") == 0.0  # rigid: its echo is one blob
    sized = TransferParams(merge_gap_m=0.05, merge_gap_per_size=0.3)
    assert sized.merge_gap("pan") == pytest.approx(0.15) and sized.merge_gap("tyre") == pytest.approx(0.05)
    with pytest.raises(InputError, match="merge_gap_by_class_m"):
        TransferParams(merge_gap_by_class_m={"pot": -0.1})
