"""Server-side domain errors; `app.main` maps them (and the core's InputError) to HTTP in one place."""

from __future__ import annotations

from typing import Any

from app.core.errors import KnotsError


class NotFoundError(KnotsError):
    """The thing asked for does not exist (404)."""


class ConflictError(KnotsError):
    """A write based on a stale version (409): `current` is what the server holds, `yours` what was sent."""

    def __init__(self, message: str, current: Any = None, yours: Any = None) -> None:
        super().__init__(message)
        self.current = current
        self.yours = yours


class TooLargeError(KnotsError):
    """An upload past the size limit (413)."""


class UnsupportedError(KnotsError):
    """A request the server understands but cannot do (400)."""
