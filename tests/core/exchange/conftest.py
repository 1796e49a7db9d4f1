"""Fixtures for the exchange tests."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
from exchange_helpers import make_items

from app.core.exchange import ExportItem


@pytest.fixture
def items_factory(tmp_path: Path) -> Callable[..., list[ExportItem]]:
    def factory(n: int = 12, **kwargs: object) -> list[ExportItem]:
        return make_items(tmp_path / "store", n, **kwargs)  # type: ignore[arg-type]

    return factory
