"""knots bench's yardstick: OpenCV contrib's anisotropic diffusion, timed apart from the project's cv2."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest

from app.core.bench import contrib_diffusion_ms

# Where `make bench` installs it: .venv/contrib beside the interpreter's environment.
CONTRIB = Path(os.environ.get("KNOTS_CONTRIB_PATH", Path(sys.prefix) / "contrib"))


def test_a_missing_contrib_build_says_how_to_install_it(tmp_path: Path) -> None:
    out = contrib_diffusion_ms(tmp_path / "nowhere", np.zeros((20, 20), np.uint8))
    assert "ms" not in out
    assert "pip install --target" in out["error"] and "opencv-contrib-python-headless" in out["error"]


def test_a_folder_without_ximgproc_is_named(tmp_path: Path) -> None:
    fake = tmp_path / "contrib" / "cv2"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("__version__ = 'fake'\n")
    out = contrib_diffusion_ms(tmp_path / "contrib", np.zeros((20, 20), np.uint8), repeats=1)
    assert "ms" not in out and "ximgproc" in out["error"]


@pytest.mark.skipif(not (CONTRIB / "cv2").is_dir(), reason="no OpenCV contrib build installed apart")
def test_the_contrib_build_is_timed_in_a_child_process() -> None:
    import cv2

    before = cv2.__file__
    out = contrib_diffusion_ms(CONTRIB, np.zeros((64, 64), np.uint8), repeats=2)
    assert out["ms"] > 0 and out["version"]
    assert cv2.__file__ == before and not hasattr(cv2, "ximgproc")  # the project's cv2 is untouched
