"""Without the `ml` extra (what `make demo` installs), training says exactly what to install."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from app.cli import cli

runner = CliRunner()


@pytest.fixture
def without_ml(monkeypatch: pytest.MonkeyPatch) -> None:
    """torch and Ultralytics as if not installed: imports fail and importlib finds no spec."""
    for name in ("torch", "ultralytics"):
        monkeypatch.setitem(sys.modules, name, None)
    monkeypatch.setattr("app.ml.yolo._ready", False)


def test_knots_train_without_torch_names_the_command_to_run(without_ml: None, tmp_path: Path) -> None:
    data_yaml = tmp_path / "set" / "data.yaml"
    data_yaml.parent.mkdir()
    data_yaml.write_text("train: images/train\nval: images/val\nnc: 1\nnames:\n  0: pot\n")
    result = runner.invoke(cli, ["train", str(data_yaml), "--out", str(tmp_path / "runs")])
    assert result.exit_code == 2, result.output
    assert "`make ml`" in result.stderr and "pip install -e '.[ml]'" in result.stderr
    assert "missing: torch, ultralytics" in result.stderr and "Traceback" not in result.output
    assert not (tmp_path / "runs").exists()


def test_knots_predict_without_torch_names_the_command_to_run(without_ml: None, tmp_path: Path) -> None:
    from tests.support.bundles import make_bundle

    weights = tmp_path / "model.pt"
    weights.write_bytes(b"not loaded")
    result = runner.invoke(cli, ["predict", str(weights), str(make_bundle(tmp_path / "b", 2))])
    assert result.exit_code == 2 and "`make ml`" in result.stderr, result.output
