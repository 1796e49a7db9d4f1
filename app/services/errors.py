"""Server-side domain errors; `app.web.responses` maps them (and the core's InputError) to HTTP."""

from __future__ import annotations

from typing import Any, TypeVar

from app.core.errors import KnotsError

Row = TypeVar("Row")


class NotFoundError(KnotsError):
    """The thing asked for does not exist (404)."""


def found(row: Row | None, missing: str) -> Row:
    """`row`, or a NotFoundError saying `missing` where there is none."""
    if row is None:
        raise NotFoundError(missing)
    return row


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


class AuthRequiredError(KnotsError):
    """No valid session or token, or a wrong name or password (401)."""


class ForbiddenError(KnotsError):
    """Signed in, but the role does not allow this, or a CSRF check failed (403)."""


class RateLimitedError(KnotsError):
    """Too many failed logins (429)."""

    def __init__(self, message: str, retry_after_s: int) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s
