"""`knots export` and `knots import` on a small bundle, including bad input."""

from __future__ import annotations

import json
from pathlib import Path

import yaml
from typer.testing import CliRunner

from app.cli import cli
from app.core.boxes import read_yolo
from tests.support.bundles import CLASSES, N_BEAMS, N_RANGES, OBJECT_COLS, OBJECT_ROWS, make_bundle

runner = CliRunner()


def test_export_yolo_with_automatic_boxes(tmp_path: Path) -> None:
    bundle = make_bundle(tmp_path / "b", 12, unpaired=1)
    result = runner.invoke(
        cli, ["export", str(bundle), "--out", str(tmp_path / "y"), "--workers", "1", "--json"]
    )
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["n_items"] == 12  # the unpaired frame has no automatic labels and is left out
    assert sum(report["splits"].values()) == 12 and report["splits"]["val"] >= 1
    data = yaml.safe_load((tmp_path / "y" / "data.yaml").read_text())
    assert data["names"] == dict(enumerate(CLASSES))
    label = next((tmp_path / "y" / "labels").rglob("s_0003.txt"))
    (box,) = read_yolo(label, N_BEAMS, N_RANGES, CLASSES)
    assert box.label == "pot"
    assert abs(box.x0 - OBJECT_COLS[0]) <= 2 and abs(box.y0 - OBJECT_ROWS[0]) <= 3


def test_label_studio_round_trip_through_the_cli(tmp_path: Path) -> None:
    bundle = make_bundle(tmp_path / "b", 8, manual_every=2)
    out = tmp_path / "ls.zip"
    result = runner.invoke(
        cli,
        [
            "export",
            str(bundle),
            "--out",
            str(out),
            "--format",
            "labelstudio",
            "--boxes",
            "manual",
            "--bundle-images",
        ],
    )
    assert result.exit_code == 0, result.output
    result = runner.invoke(
        cli, ["import", str(out), "--bundle", str(bundle), "--out", str(tmp_path / "imported"), "--json"]
    )
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert sorted(report["matched"]) == ["s_0000", "s_0002", "s_0004", "s_0006"]
    for stem in report["matched"]:
        got = read_yolo(tmp_path / "imported" / f"{stem}.txt", N_BEAMS, N_RANGES, CLASSES)
        want = read_yolo(bundle / "labels" / "sonar" / f"{stem}.txt", N_BEAMS, N_RANGES, CLASSES)
        assert [b.label for b in got] == [b.label for b in want]
        assert (
            max(
                abs(a - b)
                for g, w in zip(got, want, strict=True)
                for a, b in zip(g.xyxy, w.xyxy, strict=True)
            )
            < 0.01
        )


def test_bad_import_file_is_a_clear_error(tmp_path: Path) -> None:
    bundle = make_bundle(tmp_path / "b", 4)
    bad = tmp_path / "export.json"
    bad.write_text('[\n{"data": {}}\n,,]')
    result = runner.invoke(cli, ["import", str(bad), "--bundle", str(bundle), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2
    assert "error: export.json:3" in result.output and "Traceback" not in result.output
    assert not (tmp_path / "o").exists()


def test_export_of_missing_manual_labels_is_a_clear_error(tmp_path: Path) -> None:
    bundle = make_bundle(tmp_path / "b", 4, manual_every=0)
    result = runner.invoke(cli, ["export", str(bundle), "--out", str(tmp_path / "y"), "--boxes", "manual"])
    assert result.exit_code == 2 and "no frames with manual boxes" in result.output


def test_export_of_optical_frames_for_an_optical_detector(tmp_path: Path) -> None:
    from tests.support.bundles import OPTICAL_BOX, OPTICAL_H, OPTICAL_W

    bundle = make_bundle(tmp_path / "b", 6)
    result = runner.invoke(cli, ["export", str(bundle), "--out", str(tmp_path / "o"), "--optical", "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["n_items"] == 6
    label = next((tmp_path / "o" / "labels").rglob("o_0002.txt"))
    (box,) = read_yolo(label, OPTICAL_W, OPTICAL_H, CLASSES)
    assert box.label == "pot" and max(abs(a - b) for a, b in zip(box.xyxy, OPTICAL_BOX, strict=True)) < 0.01


def test_import_into_a_survey_of_the_database(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from app.config import get_settings

    monkeypatch.setenv("KNOTS_DATA_DIR", str(tmp_path / "data"))
    get_settings.cache_clear()
    try:
        bundle = make_bundle(tmp_path / "b", 6, manual_every=2)
        assert runner.invoke(cli, ["ingest", str(bundle)]).exit_code == 0
        tasks = tmp_path / "ls"
        assert (
            runner.invoke(
                cli,
                ["export", str(bundle), "--out", str(tasks), "--format", "labelstudio", "--boxes", "manual"],
            ).exit_code
            == 0
        )
        result = runner.invoke(cli, ["import", str(tasks / "tasks.json"), "--survey", "1", "--json"])
        assert result.exit_code == 0, result.output
        report = json.loads(result.stdout)
        assert sorted(report["matched"]) == ["s_0000", "s_0002", "s_0004"] and report["stored"]["boxes"] == 3
        again = runner.invoke(cli, ["import", str(tasks / "tasks.json"), "--survey", "1", "--as", "manual"])
        assert (
            again.exit_code == 0 and "already has manual boxes" in again.output
        )  # never overwritten silently
        exported = runner.invoke(
            cli,
            [
                "export",
                "--survey",
                "1",
                "--out",
                str(tmp_path / "s.zip"),
                "--boxes",
                "manual",
                "--format",
                "coco",
                "--json",
            ],
        )
        assert exported.exit_code == 0, exported.output
        assert json.loads(exported.stdout)["annotations"] == 3
        import zipfile

        doc = json.loads(zipfile.ZipFile(tmp_path / "s.zip").read("coco.json"))
        assert len(doc["images"]) == 3 and len(doc["annotations"]) == 3
        missing = runner.invoke(cli, ["import", str(tasks / "tasks.json"), "--survey", "7"])
        assert missing.exit_code == 2 and "survey 7 not found" in missing.output
    finally:
        get_settings.cache_clear()
