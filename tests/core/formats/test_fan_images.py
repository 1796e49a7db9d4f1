"""Fan-image data sets (fan PNGs + boxes + class masks) become sonar-only bundles of polar frames."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from app.cli import cli
from app.core.bundle import load_bundle
from app.core.errors import InputError
from app.core.formats.fanimages import parse_frame_selection, select_frames

from .fan_data import CLASSES, GEOMETRY, GEOMETRY_ARGS, OBJECTS, Sector, expected_polar_box, write_dataset

runner = CliRunner()


def _convert(data: dict[str, Path], out: Path, *extra: str, geometry: bool = True) -> tuple[int, str, str]:
    args = [
        "convert-fan",
        str(data["Images"]),
        "--out",
        str(out),
        "--classes",
        ",".join(CLASSES),
        "--ignore-class",
        "wall",
        *(GEOMETRY_ARGS if geometry else []),
        *extra,
    ]
    result = runner.invoke(cli, args)
    assert "Traceback" not in (result.stdout + result.stderr), result.stderr
    return result.exit_code, result.stdout, result.stderr


def _truth(out: Path) -> dict[str, list[tuple[str, tuple[float, ...]]]]:
    bundle = load_bundle(out)
    return {
        rec.stem: [(b.label, b.xyxy) for b in bundle.truth_sonar_boxes(rec) or []]
        for rec in bundle.sonar_frames
    }


def test_fan_images_become_a_sonar_only_bundle_with_mask_truth(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "set")
    out = tmp_path / "bundle"
    code, stdout, err = _convert(
        data, out, "--boxes", str(data["BoxAnnotations"]), "--masks", str(data["Masks"])
    )
    assert code == 0, err
    assert "3 frames" in stdout and "64 beams x 161 ranges" in stdout
    bundle = load_bundle(out)
    assert bundle.sonar_only and not bundle.optical_frames
    assert bundle.classes == ["bottle", "can", "tire"]  # the wall is left out
    geometry = bundle.geometry()
    assert geometry.n_beams == 64 and geometry.n_ranges == 161
    assert geometry.range_min_m == pytest.approx(0.8) and geometry.range_max_m == pytest.approx(4.0)
    assert geometry.bearings_deg[0] == pytest.approx(-20) and geometry.bearings_deg[-1] == pytest.approx(20)
    for rec in bundle.sonar_frames:
        truth = bundle.truth_sonar_boxes(rec)
        assert truth is not None and [b.label for b in truth] == ["can", "tire"]
        polar = bundle.read_sonar(rec)
        for box, obj in zip(truth, OBJECTS, strict=False):
            want = expected_polar_box(obj)
            # The mask's polar extent, not the loose fan box: within a pixel of the sector.
            assert np.allclose(box.xyxy, want, atol=1.01), (obj.label, box.xyxy, want)
            x0, y0, x1, y1 = (int(round(v)) for v in want)
            # The polar frame shows the object where its truth box is, the background around it.
            assert polar[y0 + 1 : y1 - 1, x0 + 1 : x1 - 1].mean() > 200
            assert polar[y0 - 8 : y0 - 3, x0:x1].mean() < 60
        # The wall (3.8-3.95 m) is in the frame, but not in the truth.
        wall_row = int(round((3.875 - 0.8) / 0.02))
        assert polar[wall_row, 10:54].mean() > 150
    sensor = json.loads((out / "sensor.json").read_text())["sonar"]
    assert sensor["format"] == "fan-images" and sensor["truth_boxes"]["from_mask"] == 6
    assert sensor["truth_boxes"]["ignored"] == 3
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging left behind


def test_without_masks_the_truth_covers_the_fan_box(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "set", n_frames=1)
    masked, boxed = tmp_path / "masked", tmp_path / "boxed"
    assert (
        _convert(data, masked, "--boxes", str(data["BoxAnnotations"]), "--masks", str(data["Masks"]))[0] == 0
    )
    assert _convert(data, boxed, "--boxes", str(data["BoxAnnotations"]))[0] == 0
    (tight,) = _truth(masked).values()
    (cover,) = _truth(boxed).values()
    for (label, t), (_, c) in zip(tight, cover, strict=True):
        # The covering box holds the object's extent ...
        assert c[0] <= t[0] + 1e-6 and c[1] <= t[1] + 1e-6 and c[2] >= t[2] - 1e-6 and c[3] >= t[3] - 1e-6
        area = lambda b: (b[2] - b[0]) * (b[3] - b[1])  # noqa: E731
        if label == "can":  # ... and for the loosely drawn can, much more than it.
            assert area(c) > 1.5 * area(t)


def test_voc_coco_and_yolo_boxes_give_the_same_truth(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "set", n_frames=2)
    results = {}
    for fmt, boxes in (("voc", data["BoxAnnotations"]), ("coco", data["coco"]), ("yolo", data["Yolo"])):
        out = tmp_path / fmt
        code, _, err = _convert(data, out, "--boxes", str(boxes), "--masks", str(data["Masks"]))
        assert code == 0, (fmt, err)
        results[fmt] = _truth(out)
    for fmt in ("coco", "yolo"):
        for stem, boxes in results["voc"].items():
            assert [label for label, _ in results[fmt][stem]] == [label for label, _ in boxes]
            for (_, a), (_, b) in zip(results[fmt][stem], boxes, strict=True):
                assert np.allclose(a, b, atol=1e-3), (fmt, a, b)


def test_voc_xmin_ymin_xmax_ymax_boxes_are_read(tmp_path: Path) -> None:
    from app.core.formats.fanimages import read_voc_xml

    from .fan_data import draw, voc_xml

    _, _, boxes = draw(OBJECTS, seed=0)
    path = tmp_path / "a.xml"
    path.write_text(voc_xml("a.png", boxes, xywh=False))
    read, size = read_voc_xml(path, "a.xml")
    assert size == (160, 200)
    assert [(b.label, b.box) for b in read] == [(o.label, tuple(float(v) for v in box)) for o, box in boxes]


def test_frames_outside_the_selection_are_never_opened(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "set", n_frames=3)
    # Frames 10 and 11 are unreadable: a selection that leaves them out must not touch them.
    for number in (10, 11):
        (data["Images"] / f"fan-{number}.png").write_bytes(b"not an image")
        (data["BoxAnnotations"] / f"fan-{number}.xml").write_text("<annotation><object>")
        (data["Masks"] / f"fan-{number}.png").write_bytes(b"nope")
    out = tmp_path / "bundle"
    code, stdout, err = _convert(
        data, out, "--boxes", str(data["BoxAnnotations"]), "--masks", str(data["Masks"]), "--frames", "0-2"
    )
    assert code == 0, err
    assert sorted(r.stem for r in load_bundle(out).sonar_frames) == ["fan-0", "fan-1", "fan-2"]
    assert "numbers 0-2" in stdout
    # Taking them in fails, naming the file.
    code, _, err = _convert(data, tmp_path / "all", "--frames", "0-10")
    assert code == 2 and "fan-10.png" in err and "cannot decode" in err
    assert not (tmp_path / "all").exists()


def test_frame_selection_syntax() -> None:
    assert parse_frame_selection("0-1199") == [(0, 1199)]
    assert parse_frame_selection("0-9, 15 ,20-21") == [(0, 9), (15, 15), (20, 21)]
    for bad in ("1199-0", "a-b", "", "3-"):
        with pytest.raises(InputError, match="frames"):
            parse_frame_selection(bad)


def test_frames_are_ordered_by_the_number_in_their_names(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "set", n_frames=12)
    chosen = select_frames(data["Images"], "2,9-10")
    assert [n for n, _ in chosen] == [2, 9, 10]
    assert [n for n, _ in select_frames(data["Images"], None)] == list(range(12))  # 2 before 10


def test_a_geometry_file_keeps_the_sonars_settings_and_options_override_it(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "set", n_frames=1)
    geometry = tmp_path / "aris.json"
    geometry.write_text(json.dumps(GEOMETRY))
    by_options, by_file = tmp_path / "options", tmp_path / "file"
    boxes = ("--boxes", str(data["BoxAnnotations"]), "--masks", str(data["Masks"]))
    assert _convert(data, by_options, *boxes)[0] == 0
    assert _convert(data, by_file, *boxes, "--geometry", str(geometry), geometry=False)[0] == 0
    assert _truth(by_options) == _truth(by_file)
    code, stdout, _ = _convert(
        data, tmp_path / "rows", *boxes, "--geometry", str(geometry), "--range-rows", "81", geometry=False
    )
    assert code == 0 and "64 beams x 81 ranges" in stdout


def _dataset_with(tmp_path: Path, change) -> tuple[dict[str, Path], Path]:  # type: ignore[no-untyped-def]
    data = write_dataset(tmp_path / "set", n_frames=2)
    change(data)
    return data, tmp_path / "bundle"


@pytest.mark.parametrize(
    ("change", "args", "needle"),
    [
        (lambda d: None, ("--geometry-less",), "[apex_px]: missing; give --apex X,Y"),
        (
            lambda d: (d["BoxAnnotations"] / "fan-1.xml").write_text(
                (d["BoxAnnotations"] / "fan-1.xml").read_text().replace("<x>", "<x>1", 1)
            ),
            (),
            "BoxAnnotations/fan-1.xml:",
        ),
        (
            lambda d: cv2.imwrite(str(d["Masks"] / "fan-1.png"), np.zeros((100, 160), np.uint8)),
            (),
            "Masks/fan-1.png: mask is 160x100, its image fan-1.png is 160x200",
        ),
        (
            lambda d: (d["BoxAnnotations"] / "fan-0.xml").write_text(
                (d["BoxAnnotations"] / "fan-0.xml").read_text().replace("<name>tire", "<name>kettle")
            ),
            (),
            "unknown class 'kettle'",
        ),
        (
            lambda d: cv2.imwrite(str(d["Masks"] / "fan-0.png"), np.full((200, 160), 9, np.uint8)),
            (),
            "holds mask value 9, but only 4 classes",
        ),
    ],
    ids=["no-geometry", "box-outside", "mask-size", "unknown-class", "mask-value"],
)
def test_bad_input_is_named_and_nothing_is_written(tmp_path: Path, change, args, needle: str) -> None:  # type: ignore[no-untyped-def]
    data, out = _dataset_with(tmp_path, change)
    no_geometry = args == ("--geometry-less",)
    code, _, err = _convert(
        data,
        out,
        "--boxes",
        str(data["BoxAnnotations"]),
        "--masks",
        str(data["Masks"]),
        geometry=not no_geometry,
    )
    assert code == 2 and needle in err, err
    assert any(line.startswith("error: ") and needle in line for line in err.splitlines())
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_a_box_outside_the_image_names_its_line_and_field(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "set", n_frames=1)
    xml = data["BoxAnnotations"] / "fan-0.xml"
    text = xml.read_text()
    xml.write_text(text.replace("<w>", "<w>9", 1))  # the first box grows past the right edge
    code, _, err = _convert(data, tmp_path / "b", "--boxes", str(data["BoxAnnotations"]))
    line = next(i for i, raw in enumerate(text.splitlines(), start=1) if "<bndbox>" in raw)
    assert code == 2 and f"BoxAnnotations/fan-0.xml:{line} [bndbox]" in err and "outside the 160x200" in err


def test_a_geometry_that_misses_the_image_is_refused(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "set", n_frames=1)
    code, _, err = _convert(data, tmp_path / "b", "--far-px", "400")
    assert code == 2 and "[geometry]" in err and "outside the 160x200 image" in err


def test_an_existing_folder_is_kept_unless_an_earlier_conversion_wrote_it(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "set", n_frames=1)
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    code, _, err = _convert(data, mine, "--force")
    assert code == 2 and "--force replaces only those" in err and (mine / "notes.txt").is_file()
    out = tmp_path / "bundle"
    assert _convert(data, out)[0] == 0
    assert _convert(data, out)[0] == 2
    code, _, _ = _convert(data, out, "--force", "--boxes", str(data["BoxAnnotations"]))
    assert code == 0 and _truth(out)["fan-0"]


def test_a_sonar_only_bundle_says_so_when_the_camera_is_asked_for(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "set", n_frames=1, objects=[Sector("can", (2.0, 2.4), (-8.0, -3.0))])
    out = tmp_path / "bundle"
    assert _convert(data, out, "--boxes", str(data["BoxAnnotations"]))[0] == 0
    bundle = load_bundle(out)
    with pytest.raises(InputError, match="sonar-only"):
        _ = bundle.camera


def test_a_stretched_fan_gives_the_same_polar_truth_as_a_square_one(tmp_path: Path) -> None:
    """Exports that resize the fan to fit their image stretch it: x and y pixels differ in size."""
    square = write_dataset(tmp_path / "square", n_frames=1)
    stretched = write_dataset(tmp_path / "stretched", n_frames=1, m_per_px=(0.025, 0.02))
    truth = {}
    for name, data, scale in (("square", square, "0.02"), ("stretched", stretched, "0.025,0.02")):
        out = tmp_path / f"{name}-bundle"
        masks = ("--boxes", str(data["BoxAnnotations"]), "--masks", str(data["Masks"]))
        # The last option wins: --m-per-px given again overrides the square one of GEOMETRY_ARGS.
        code, _, err = _convert(data, out, *masks, "--m-per-px", scale)
        assert code == 0, err
        truth[name] = _truth(out)["fan-0"]
    for (label, a), (_, b), obj in zip(truth["square"], truth["stretched"], OBJECTS, strict=False):
        assert np.allclose(a, expected_polar_box(obj), atol=1.01), label
        assert np.allclose(b, expected_polar_box(obj), atol=1.01), label


def test_frames_drawn_with_another_fan_are_flagged_or_skipped(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "set", n_frames=3)
    write_dataset(tmp_path / "set", n_frames=2, start=3, m_per_px=(0.025, 0.02))  # another set-up
    boxes = ("--boxes", str(data["BoxAnnotations"]))
    out = tmp_path / "all"
    assert _convert(data, out, *boxes)[0] == 0
    sensor = json.loads((out / "sensor.json").read_text())["sonar"]
    assert sensor["n_frames"] == 5 and sensor["other_fan_frames"] == [3, 4]
    assert any("another fan" in w for w in sensor["warnings"])
    code, stdout, _ = _convert(data, tmp_path / "one", *boxes, "--skip-other-fans")
    assert code == 0 and "skipped 2 frames" in stdout
    assert [r.stem for r in load_bundle(tmp_path / "one").sonar_frames] == ["fan-0", "fan-1", "fan-2"]


def test_coco_and_yolo_problems_are_named(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "set", n_frames=1)
    coco = json.loads(data["coco"].read_text())
    coco["annotations"][1]["category_id"] = 99
    data["coco"].write_text(json.dumps(coco))
    code, _, err = _convert(data, tmp_path / "a", "--boxes", str(data["coco"]))
    assert code == 2 and "coco.json [annotations[1].category_id]: category_id 99" in err
    yolo = data["Yolo"] / "fan-0.txt"
    yolo.write_text(yolo.read_text() + "7 0.5 0.5 0.1 0.1\n")
    code, _, err = _convert(data, tmp_path / "b", "--boxes", str(data["Yolo"]))
    assert code == 2 and "Yolo/fan-0.txt:4: unknown class id 7" in err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
