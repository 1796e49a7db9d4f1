"""Machine learning (Ultralytics YOLO, torch). Import submodules lazily: they are heavy."""

from __future__ import annotations

import importlib.util

from app.core.errors import KnotsError

ML_PACKAGES = ("torch", "ultralytics")
ML_MISSING = (
    "training and detection need the 'ml' extra (PyTorch and Ultralytics, not installed here; "
    "`make demo` leaves them out): run `make ml` in the KnOTS Studio folder "
    "(or `pip install -e '.[ml]'` in its virtualenv), then try again"
)


def require_ml() -> None:
    """Raise a message saying what to install when torch or Ultralytics is missing."""
    missing = [name for name in ML_PACKAGES if importlib.util.find_spec(name) is None]
    if missing:
        raise KnotsError(f"{ML_MISSING} (missing: {', '.join(missing)})")
