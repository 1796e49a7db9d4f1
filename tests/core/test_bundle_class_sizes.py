"""survey.json's optional class_sizes_m: read, checked against the class list, exposed on the bundle."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from app.core.bundle import load_bundle
from tests.core.test_bundle import _problems, write_bundle


def with_sizes(tmp_path: Path, sizes: object) -> Path:
    root = write_bundle(tmp_path / "b")
    survey = json.loads((root / "survey.json").read_text())
    survey["class_sizes_m"] = sizes
    (root / "survey.json").write_text(json.dumps(survey))
    return root


def test_sizes_load_for_the_classes_they_name(tmp_path: Path) -> None:
    root = with_sizes(tmp_path, {"pot": 0.4, "person": 2})
    assert load_bundle(root).class_sizes_m == {"pot": 0.4, "person": 2.0}


def test_a_bundle_without_sizes_has_none(tmp_path: Path) -> None:
    assert load_bundle(write_bundle(tmp_path / "b")).class_sizes_m == {}


@pytest.mark.parametrize(
    ("sizes", "needle"),
    [
        ({"diver": 1.7}, "'diver', which is not one of the survey's classes"),
        ({"pot": 0}, "size of 'pot' must be a positive number of metres, got 0"),
        ({"pot": -0.4}, "got -0.4"),
        ({"pot": "big"}, "got 'big'"),
        ({"pot": True}, "got True"),
        ([0.4, 0.5], 'must be an object like {"person": 1.7}'),
    ],
)
def test_bad_sizes_are_named_by_file_and_field(tmp_path: Path, sizes: object, needle: str) -> None:
    problems = _problems(with_sizes(tmp_path, sizes))
    assert len(problems) == 1
    assert problems[0].startswith("survey.json [class_sizes_m]") and needle in problems[0], problems
