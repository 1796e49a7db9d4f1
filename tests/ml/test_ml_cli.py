"""`knots train` and `knots predict` end to end on a small bundle, offline (slow: trains one epoch)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner
from yolo_helpers import no_network

from app.cli import cli
from tests.support.bundles import CLASSES, make_bundle

pytest.importorskip("ultralytics")
runner = CliRunner()


@pytest.mark.slow
def test_export_train_predict_and_score(tmp_path: Path) -> None:
    bundle = make_bundle(tmp_path / "b", 16, manual_every=2)
    assert (
        runner.invoke(cli, ["export", str(bundle), "--out", str(tmp_path / "y"), "--workers", "1"]).exit_code
        == 0
    )
    with no_network():
        result = runner.invoke(
            cli,
            [
                "train",
                str(tmp_path / "y" / "data.yaml"),
                "--out",
                str(tmp_path / "run"),
                "--epochs",
                "1",
                "--imgsz",
                "64",
                "--batch",
                "8",
                "--json",
            ],
        )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    weights = Path(summary["best_weights"])
    assert weights.is_file() and summary["epochs_run"] == 1
    with no_network():
        result = runner.invoke(
            cli,
            [
                "predict",
                str(weights),
                str(bundle),
                "--against",
                "manual",
                "--conf",
                "0.001",
                "--imgsz",
                "64",
                "--out",
                str(tmp_path / "pred"),
                "--json",
            ],
        )
    assert result.exit_code == 0, result.output
    table = json.loads(result.stdout)
    assert set(table) == {*CLASSES, "all"} and table["pot"]["instances"] == 8 and table["pot"]["images"] == 8
    assert all(0 <= row["map50"] <= 1 for row in table.values())
    assert len(list((tmp_path / "pred").glob("*.txt"))) == 8  # the frames scored
    result = runner.invoke(cli, ["predict", str(weights), str(bundle), "--map", "pot=seal"])
    assert result.exit_code == 2 and "not survey classes" in result.output
