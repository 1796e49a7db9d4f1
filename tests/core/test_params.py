"""Parameter presets, overrides and the range of every parameter."""

from __future__ import annotations

import pytest

from app.core.errors import InputError
from app.core.params import BOUNDS, PRESETS, TransferParams, preset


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
    assert paper.range_method == "clusters"


def test_no_preset_names_a_class() -> None:
    # What the engine knows of a class comes from the survey (survey.json "class_sizes_m").
    for params in PRESETS.values():
        assert params.class_sizes_m == {}
        for value in params.to_dict().values():
            assert not isinstance(value, dict) or not value


def test_default_preset_reads_the_band_profile_with_geometric_mapping() -> None:
    default = preset("default")
    assert default.mapping == "geometric"
    assert default.range_method == "band"
    assert default.diffusion_iterations == 0


def test_physical_sizes_resolve_to_pixels_per_grid() -> None:
    params = TransferParams(closing_range_m=0.24, closing_bearing_deg=2.5)
    coarse = params.closing_kernel(range_step_m=0.04, beam_step_deg=0.5)
    fine = params.closing_kernel(range_step_m=0.01, beam_step_deg=0.125)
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
            "min_run_m": "none",
            "class_sizes_m": '{"pot": 0.45}',
        }
    )
    assert params.row_sigma == 9.0 and isinstance(params.row_sigma, float)
    assert params.mapping == "geometric"
    assert params.closing_range_m == 0.3
    assert params.diffusion_iterations == 3
    assert params.min_run_m is None
    assert params.class_sizes_m == {"pot": 0.45}
    assert preset("paper").row_sigma == 11.0  # presets are not changed


def test_survey_sizes_fill_in_and_the_callers_own_sizes_win() -> None:
    params = TransferParams(class_sizes_m={"diver": 1.8})
    merged = params.with_class_sizes({"diver": 1.7, "Tire": 0.6})
    assert merged.class_sizes_m == {"diver": 1.8, "Tire": 0.6}


@pytest.mark.parametrize(
    ("name", "value", "needle"),
    [
        ("row_sigmas", "3", "unknown parameter"),
        ("mapping", "polar", "must be one of"),
        ("diffusion_iterations", "2.5", "integer"),
        ("row_sigma", "abc", "finite number"),
        ("diffusion_step", "0.5", "unstable"),
        ("closing_px", "0", "must be in [1, 101]"),
        # Each of these was accepted before and cost a 500 or a worker busy for a minute.
        ("closing_px", "1e8", "must be in [1, 101] (pixels), got 1e+08"),
        ("closing_range_m", "1e6", "must be in [0.001, 2] (metres)"),
        ("band_smooth_m", "1e6", "must be in [0, 0.5] (metres)"),
        ("diffusion_iterations", "100000", "must be in [0, 100]"),
        ("class_sizes_m", '{"pot": -1}', "sizes must be metres in [0.001, 100]"),
        ("edge_sigma", "5", "must not exceed seed_sigma"),
    ],
)
def test_bad_override_names_the_parameter_and_its_range(name: str, value: str, needle: str) -> None:
    with pytest.raises(InputError) as info:
        preset("default").with_overrides({name: value})
    problem = info.value.problems[0]
    assert problem.field == name
    assert needle in problem.message


@pytest.mark.parametrize("name", sorted(BOUNDS))
def test_every_bound_admits_its_ends_and_refuses_beyond(name: str) -> None:
    lo, hi, unit = BOUNDS[name]
    base = preset("default")
    for ok in (lo, hi):
        # edge_sigma may not exceed seed_sigma: move the other one out of the way.
        values: dict[str, float] = {name: ok}
        if name == "edge_sigma":
            values["seed_sigma"] = 50.0
        elif name == "seed_sigma":
            values["edge_sigma"] = 0.0
        TransferParams.from_dict(values, base=base)
    span = max(hi - lo, 1)
    for beyond in (lo - span, hi + span):
        with pytest.raises(InputError) as info:
            TransferParams.from_dict({name: beyond}, base=base)
        assert info.value.problems[0].field == name
        assert (
            f"[{lo:g}, {hi:g}]" in info.value.problems[0].message and unit in info.value.problems[0].message
        )
    assert f"``{name}``: [{lo:g}, {hi:g}]" in (TransferParams.__doc__ or "")


def test_dict_round_trip() -> None:
    params = preset("default").with_overrides({"row_sigma": "7"})
    assert TransferParams.from_dict(params.to_dict()) == params


def test_unknown_preset_is_an_input_error() -> None:
    with pytest.raises(InputError, match="unknown preset"):
        preset("fast")
