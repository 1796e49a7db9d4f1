"""Session fixtures shared by every test area: small simulated survey bundles."""

from __future__ import annotations

from pathlib import Path

import pytest

from app.core.sim import SimConfig, simulate_survey

# Small frames keep the session fixture to a few seconds; the full-size one mirrors real data.
SMALL = SimConfig(
    pairs=24,
    seed=7,
    n_beams=128,
    n_ranges=400,
    optical_width=320,
    optical_height=240,
    calibration_images=8,
    manual_fraction=0.5,
    name="small simulated survey",
)
FULL = SimConfig(
    pairs=12, seed=11, calibration_images=0, manual_fraction=0.5, name="full-size simulated survey"
)


@pytest.fixture(scope="session")
def sim_bundle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small simulated bundle (24 pairs, 128 beams x 400 ranges, 320x240 optical), made once per session."""
    return simulate_survey(tmp_path_factory.mktemp("sim") / "bundle", SMALL)


@pytest.fixture(scope="session")
def sim_bundle_full(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A simulated bundle at the default 512 beams x 1500 ranges (12 pairs), made once per session."""
    return simulate_survey(tmp_path_factory.mktemp("sim_full") / "bundle", FULL)
