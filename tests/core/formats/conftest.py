"""Where the real recordings live: ../shared/fixtures next to the repo, or $KNOTS_FIXTURES."""

from __future__ import annotations

import os
from pathlib import Path

import pytest


def fixtures_dir() -> Path:
    env = os.environ.get("KNOTS_FIXTURES")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[3].parent / "shared" / "fixtures"


@pytest.fixture
def real_fixture():
    """Path of a real recording, or a visible skip when the fixtures folder is absent."""

    def get(relative: str) -> Path:
        path = fixtures_dir() / relative
        if not path.exists():
            pytest.skip(f"real recording {relative} not found under {fixtures_dir()} (set KNOTS_FIXTURES)")
        return path

    return get
