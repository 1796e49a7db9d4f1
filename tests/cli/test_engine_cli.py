"""The engine commands: transfer, autolabel, evaluate, calibrate, bench."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from app.cli import cli
from app.core.bundle import load_bundle

runner = CliRunner()


def _sonar_files(tmp_path: Path) -> tuple[Path, Path]:
    image = np.full((200, 64), 5, np.uint8)
    image[120:140, 30:34] = 200
    png = tmp_path / "frame.png"
    cv2.imwrite(str(png), image)
    spec = tmp_path / "sonar.json"
    spec.write_text(
        json.dumps({"range_min_m": 0, "range_max_m": 10, "fov_deg": 60, "n_beams": 64, "spacing": "uniform"})
    )
    return png, spec


def _run(*args: str) -> tuple[int, str, str]:
    result = runner.invoke(cli, list(args))
    assert "Traceback" not in (result.stdout + result.stderr), result.stderr
    return result.exit_code, result.stdout, result.stderr


def test_transfer_by_azimuth_prints_boxes_and_misses_as_json(tmp_path: Path) -> None:
    png, spec = _sonar_files(tmp_path)
    code, out, _ = _run(
        "transfer",
        str(png),
        "--sonar-json",
        str(spec),
        "--azimuth",
        "pot:-3:3",
        "--azimuth",
        "pan:20:25",
        "--preset",
        "paper",
        "--json",
    )
    assert code == 0
    data = json.loads(out)
    assert set(data) == {"boxes", "misses"}
    box = data["boxes"][0]
    assert box["class"] == "pot" and 118 <= box["y0"] <= 122 and 138 <= box["y1"] <= 142
    assert box["range_m"][0] == pytest.approx(6.0, abs=0.2)
    assert data["misses"][0]["class"] == "pan" and data["misses"][0]["reason"]
    assert 0.0 <= box["confidence"] <= 1.0


def test_transfer_json_carries_each_boxs_confidence_and_a_huge_parameter_is_refused(tmp_path: Path) -> None:
    png, spec = _sonar_files(tmp_path)
    code, out, _ = _run("transfer", str(png), "--sonar-json", str(spec), "--azimuth", "Tire:-3:3", "--json")
    assert code == 0
    (box,) = json.loads(out)["boxes"]
    assert box["class"] == "Tire" and box["confidence"] > 0.5  # a lone bright echo
    code, _, err = _run(
        "transfer", str(png), "--sonar-json", str(spec), "--azimuth", "Tire:-3:3", "--param", "closing_px=1e8"
    )
    assert code == 2 and "closing_px" in err and "must be in [1, 101]" in err


def test_transfer_with_optical_boxes_and_a_camera(tmp_path: Path) -> None:
    png, spec = _sonar_files(tmp_path)
    camera = tmp_path / "camera.json"
    camera.write_text(
        json.dumps({"width": 640, "height": 480, "fx": 554.3, "fy": 554.3, "cx": 320, "cy": 240})
    )
    boxes = tmp_path / "boxes.json"
    boxes.write_text(json.dumps([{"class": "pot", "x0": 290, "y0": 200, "x1": 350, "y1": 260}]))
    code, out, _ = _run(
        "transfer",
        str(png),
        "--sonar-json",
        str(spec),
        "--optical-boxes",
        str(boxes),
        "--camera-json",
        str(camera),
        "--param",
        "cluster_choice=nearest",
        "--json",
    )
    assert code == 0, out
    assert json.loads(out)["boxes"][0]["class"] == "pot"


@pytest.mark.parametrize(
    ("make", "needle"),
    [
        ("wrong_size", "sonar.json declares 64 beams"),
        ("sixteen_bit", "not 8-bit"),
        ("bad_json", "sonar.json:1: malformed JSON"),
        ("bad_param", "[row_sigmas]"),
        ("bad_value", "[diffusion_step]"),
        ("bad_azimuth", "expected CLASS:DEG0:DEG1"),
        ("reversed_box", "reversed"),
        ("nan_box", "finite"),
        ("outside_box", "outside"),
        ("unknown_class", "unknown class id 5"),
    ],
)
def test_bad_input_gets_a_clear_error_and_exit_code_2(tmp_path: Path, make: str, needle: str) -> None:
    png, spec = _sonar_files(tmp_path)
    camera = tmp_path / "camera.json"
    camera.write_text(
        json.dumps({"width": 640, "height": 480, "fx": 554.3, "fy": 554.3, "cx": 320, "cy": 240})
    )
    args = ["transfer", str(png), "--sonar-json", str(spec), "--azimuth", "pot:-3:3"]
    boxes = tmp_path / "boxes.json"
    if make == "wrong_size":
        cv2.imwrite(str(png), np.zeros((200, 60), np.uint8))
    elif make == "sixteen_bit":
        cv2.imwrite(str(png), np.zeros((200, 64), np.uint16))
    elif make == "bad_json":
        spec.write_text('{"range_max_m": 10,, }')
    elif make == "bad_param":
        args += ["--param", "row_sigmas=3"]
    elif make == "bad_value":
        args += ["--param", "diffusion_step=2"]
    elif make == "bad_azimuth":
        args[-1] = "pot-3"
    elif make in ("reversed_box", "nan_box", "outside_box"):
        values = {
            "reversed_box": [350, 200, 290, 260],
            "nan_box": [float("nan"), 200, 290, 260],
            "outside_box": [900, 200, 950, 260],
        }[make]
        boxes.write_text(
            json.dumps([dict(zip(("x0", "y0", "x1", "y1"), values, strict=True), **{"class": "pot"})])
        )
        args = args[:4] + ["--optical-boxes", str(boxes), "--camera-json", str(camera)]
    elif make == "unknown_class":
        labels = tmp_path / "boxes.txt"
        labels.write_text("5 0.5 0.5 0.1 0.1\n")
        args = args[:4] + ["--optical-boxes", str(labels), "--camera-json", str(camera)]
    code, _, err = _run(*args)
    assert code == 2
    assert err.startswith("error: ") and needle in err


def test_autolabel_writes_yolo_labels_per_sonar_frame(sim_bundle: Path, tmp_path: Path) -> None:
    out = tmp_path / "auto"
    code, stdout, _ = _run("autolabel", str(sim_bundle), "--out", str(out), "--workers", "1")
    assert code == 0, stdout
    bundle = load_bundle(sim_bundle)
    files = sorted(p.stem for p in out.glob("*.txt"))
    assert files and set(files) <= {r.stem for r in bundle.sonar_frames}
    lines = [line for p in out.glob("*.txt") for line in p.read_text().splitlines()]
    assert lines
    for line in lines:
        class_id, *values = line.split()
        assert 0 <= int(class_id) < len(bundle.classes)
        assert all(0.0 <= float(v) <= 1.0 for v in values[:4])
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging left behind


def test_autolabel_save_conf_ends_each_line_with_the_transfer_confidence(
    sim_bundle: Path, tmp_path: Path
) -> None:
    from app.core.params import preset
    from app.core.transfer import label_bundle

    out = tmp_path / "auto"
    code, stdout, _ = _run("autolabel", str(sim_bundle), "--out", str(out), "--workers", "1", "--save-conf")
    assert code == 0, stdout
    bundle = load_bundle(sim_bundle)
    want = {
        bundle.sonar_frames[r.sonar_index].stem: [round(d.confidence, 4) for d in r.boxes]
        for r in label_bundle(bundle, preset("default"))
        if r.optical_index >= 0
    }
    got = {p.stem: [float(line.split()[5]) for line in p.read_text().splitlines()] for p in out.glob("*.txt")}
    assert got == want and any(got.values())
    assert all(0.0 <= c <= 1.0 for values in got.values() for c in values)


def test_evaluate_prints_table_one_and_default_beats_paper(sim_bundle: Path) -> None:
    tables = {}
    for name in ("paper", "default"):
        code, out, _ = _run(
            "evaluate", str(sim_bundle), "--against", "truth", "--preset", name, "--json", "--workers", "1"
        )
        assert code == 0, out
        tables[name] = json.loads(out)
    keys = {
        "n",
        "n_overlap",
        "n_iou_gt_05",
        "mean_iou",
        "mean_iou_se",
        "mean_iou_overlap",
        "mean_iou_overlap_se",
        "misses",
        "false_positives",
    }
    assert set(tables["default"]) == {"person", "pot", "pan", "all"}
    assert keys <= set(tables["default"]["all"])
    assert tables["default"]["all"]["n"] > 0
    assert tables["default"]["all"]["mean_iou"] > tables["paper"]["all"]["mean_iou"]
    # The transfer's own share: objects the detector found, the ones it missed counted apart.
    row = tables["default"]["all"]
    given = row["given_detection"]
    assert given["n"] + row["not_detected"] == row["n"] and given["n"] > 0
    assert given["n_overlap"] <= given["n"] and 0.0 <= given["mean_iou"] <= 1.0
    assert sum(tables["default"][c]["not_detected"] for c in ("person", "pot", "pan")) == row["not_detected"]
    code, out, _ = _run("evaluate", str(sim_bundle), "--against", "manual", "--workers", "1")
    assert code == 0 and "mean IOU" in out


def test_evaluate_without_references_says_where_they_go(tmp_path: Path, sim_bundle: Path) -> None:
    code, _, err = _run("evaluate", str(sim_bundle), "--against", "ground")
    assert code == 2 and "--against" in err


def test_calibrate_writes_camera_json_and_reports_rms(sim_bundle: Path, tmp_path: Path) -> None:
    out = tmp_path / "camera.json"
    code, stdout, _ = _run("calibrate", str(sim_bundle), "--out", str(out), "--json")
    assert code == 0, stdout
    report = json.loads(stdout)
    assert report["rms_px"] < 1.0 and report["n_views"] >= 3
    assert json.loads(out.read_text())["width"] == report["camera"]["width"]


def test_bench_reports_the_whole_per_pair_path() -> None:
    code, out, _ = _run("bench", "--json", "--pairs", "2", "--workers", "2")
    assert code == 0, out
    report = json.loads(out)
    assert report["frame"] == {"beams": 512, "ranges": 1500, "optical_boxes": 2}
    assert report["ms_per_pair"] > 0 and report["pairs_per_s"] > 0 and report["pairs_per_s_all_cores"] > 0
    assert {"brighten", "diffuse", "binarise", "close", "transfer"} <= set(report["stages_ms"])


@pytest.fixture(scope="module")
def fan_bundle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A sonar-only bundle converted from synthetic fan images: two bright objects per frame."""
    from app.core.formats.fanimages import FanDataset, convert_fan_images, fan_geometry
    from tests.core.formats.fan_data import CLASSES, GEOMETRY, write_dataset

    root = tmp_path_factory.mktemp("fan")
    data = write_dataset(root / "set", n_frames=6)
    dataset = FanDataset(
        data["Images"],
        fan_geometry(GEOMETRY),
        CLASSES,
        boxes=data["BoxAnnotations"],
        masks_dir=data["Masks"],
        ignore=["wall"],
    )
    convert_fan_images(dataset, root / "bundle")
    return root / "bundle"


def _evaluate_json(bundle: Path, *args: str) -> dict[str, Any]:
    code, out, err = _run("evaluate", str(bundle), "--against", "truth", "--json", "--workers", "1", *args)
    assert code == 0, err
    return json.loads(out)


TABLE_KEYS = {
    "n",
    "n_overlap",
    "n_iou_gt_05",
    "mean_iou",
    "mean_iou_se",
    "mean_iou_overlap",
    "mean_iou_overlap_se",
    "misses",
    "false_positives",
}


def test_evaluate_with_truth_bands_scores_a_sonar_only_bundle(fan_bundle: Path) -> None:
    table = _evaluate_json(fan_bundle, "--bands", "truth")
    assert set(table) == {"bottle", "can", "tire", "all"}
    assert all(set(row) == TABLE_KEYS for row in table.values())  # the same Table I as with optical bands
    assert table["all"]["n"] == 12 and table["can"]["n"] == 6 and table["bottle"]["n"] == 0
    # Bright objects on a dark floor, given their exact bearings: each is found at its range.
    assert table["all"]["n_overlap"] == 12 and table["all"]["mean_iou"] > 0.6
    code, out, _ = _run("evaluate", str(fan_bundle), "--against", "truth", "--bands", "truth")
    assert code == 0 and "bands from the truth boxes" in out and "mean IOU" in out


def test_band_jitter_is_seeded_and_moves_the_bands(fan_bundle: Path) -> None:
    exact = _evaluate_json(fan_bundle, "--bands", "truth")
    a = _evaluate_json(fan_bundle, "--bands", "truth", "--band-jitter-deg", "4", "--seed", "1")
    b = _evaluate_json(fan_bundle, "--bands", "truth", "--band-jitter-deg", "4", "--seed", "1")
    assert a == b
    assert a["all"]["mean_iou"] < exact["all"]["mean_iou"] - 0.05


def test_given_band_edges_move_by_the_jitter_asked_for() -> None:
    from app.cli.engine import given_bands
    from app.core.boxes import Box
    from app.core.geometry import SonarGeometry

    geometry = SonarGeometry(1.0, 10.0, 100, np.linspace(-30, 30, 121), yaw_offset_deg=2.0)
    boxes = [Box(50.5, 10, 70.5, 20, "pot")] * 4000  # bearing -5 .. +5 degrees
    exact = given_bands(boxes[:1], geometry, 0.0, np.random.default_rng(0))
    assert exact == [("pot", pytest.approx(-3.0), pytest.approx(7.0))]  # camera azimuth = bearing + yaw
    moved = np.array([b[1:] for b in given_bands(boxes, geometry, 1.0, np.random.default_rng(0))])
    assert np.std(moved[:, 0]) == pytest.approx(1.0, abs=0.05)
    assert np.mean(moved[:, 1]) == pytest.approx(7.0, abs=0.05)
    assert np.all(moved[:, 1] > moved[:, 0])


def test_evaluate_with_truth_bands_on_a_bundle_with_optical_frames(sim_bundle: Path) -> None:
    table = _evaluate_json(sim_bundle, "--bands", "truth")
    bundle = load_bundle(sim_bundle)
    n_truth = sum(len(bundle.truth_sonar_boxes(r) or []) for r in bundle.sonar_frames)
    assert table["all"]["n"] == n_truth  # every truth box, whether the camera shows it or not
    assert "given_detection" not in table["all"]


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("--bands", "truth", "--against", "manual"), "use it with --against truth"),
        (("--band-jitter-deg", "1"), "use it with --bands truth"),
        (("--bands", "truth", "--band-jitter-deg", "-1"), "[band_jitter_deg]"),
        (("--bands", "lidar"), "[bands]: --bands must be 'optical' or 'truth'"),
        ((), "sonar-only (no optical frames to transfer); evaluate it with --bands truth"),
    ],
)
def test_evaluate_band_options_are_checked(fan_bundle: Path, args: tuple[str, ...], needle: str) -> None:
    code, _, err = _run("evaluate", str(fan_bundle), *args)
    assert code == 2 and needle in err, err


def test_truth_bands_on_two_processes_give_the_one_process_table(fan_bundle: Path) -> None:
    one = _evaluate_json(fan_bundle, "--bands", "truth", "--band-jitter-deg", "2", "--seed", "5")
    code, out, err = _run(
        "evaluate", str(fan_bundle), "--against", "truth", "--json", "--workers", "2",
        "--bands", "truth", "--band-jitter-deg", "2", "--seed", "5",
    )  # fmt: skip
    assert code == 0, err
    assert json.loads(out) == one
