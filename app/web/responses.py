"""How the app answers: orjson for the busiest reads (and where they run, `run_read`), and every error
mapped to HTTP in one place.

Routes that return pydantic models keep FastAPI's own serialisation; the pair list and pair detail
build JSON-ready dicts straight from database rows and answer them with `FastJSONResponse`.
Errors answer `{"detail": ...}` saying what to fix; a browser asking for a page gets the login page
or an error page instead.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar
from urllib.parse import quote

import orjson
from fastapi import FastAPI, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse, RedirectResponse, Response
from sqlmodel import Session

from app.core.errors import InputError, KnotsError
from app.services.errors import (
    AuthRequiredError,
    ConflictError,
    ForbiddenError,
    NotFoundError,
    RateLimitedError,
    TooLargeError,
    UnsupportedError,
)


class FastJSONResponse(JSONResponse):
    """orjson-encoded JSON (datetimes as ISO 8601, enums as their values, NaN as null)."""

    def render(self, content: Any) -> bytes:
        return orjson.dumps(content, option=orjson.OPT_NON_STR_KEYS)


T = TypeVar("T")


async def run_read(session: Session, work: Callable[[], T]) -> T:
    """Run an async route's database read in the event loop on SQLite, in the thread pool on PostgreSQL.

    A SQLite read is a library call of a few milliseconds that never waits for a lock (WAL), so it runs
    in the loop without thread hand-offs. A PostgreSQL query waits for the server's answer: in the loop
    that wait would stall every other request of the web process (a pair detail queued behind a
    200 ms count), so it waits in a thread while the loop serves the others.
    """
    if session.get_bind().dialect.name == "sqlite":
        return work()
    return await run_in_threadpool(work)


def error_response(exc: KnotsError) -> JSONResponse:
    """Domain errors to HTTP: every answer is {"detail": ...} saying what to fix."""
    if isinstance(exc, InputError):
        located = any(p.file or p.line is not None for p in exc.problems)
        if located or len(exc.problems) > 1:
            return JSONResponse({"detail": [p.as_dict() for p in exc.problems]}, status_code=422)
        return JSONResponse({"detail": str(exc.problems[0])}, status_code=422)
    if isinstance(exc, NotFoundError):
        return JSONResponse({"detail": str(exc)}, status_code=404)
    if isinstance(exc, ConflictError):
        # Both versions, so the client can show them side by side and lose neither.
        return JSONResponse({"detail": str(exc), "current": exc.current, "yours": exc.yours}, status_code=409)
    if isinstance(exc, TooLargeError):
        return JSONResponse({"detail": str(exc)}, status_code=413)
    if isinstance(exc, UnsupportedError):
        return JSONResponse({"detail": str(exc)}, status_code=415)
    return JSONResponse({"detail": str(exc)}, status_code=422)


def _wants_html(request: Request) -> bool:
    return not request.url.path.startswith("/api/") and "text/html" in request.headers.get("accept", "")


def install_error_handlers(app: FastAPI) -> None:
    """Domain errors, out-of-range numbers and 401 / 403 / 429: JSON for the API, pages for browsers."""

    @app.exception_handler(KnotsError)
    async def on_domain_error(_request: Request, exc: KnotsError) -> JSONResponse:
        return error_response(exc)

    @app.exception_handler(OverflowError)
    async def on_overflow(_request: Request, _exc: OverflowError) -> JSONResponse:
        # An id past what SQLite can hold (2**63) is the caller's input, not a server fault (fuzzing).
        detail = "a number in the request is out of range: ids and counts fit in 64 bits"
        return JSONResponse({"detail": detail}, status_code=422)

    @app.exception_handler(AuthRequiredError)
    async def on_auth_required(request: Request, exc: AuthRequiredError) -> Response:
        if _wants_html(request):
            target = request.url.path + (f"?{request.url.query}" if request.url.query else "")
            return RedirectResponse(f"/login?next={quote(target, safe='')}", status_code=303)
        return JSONResponse({"detail": str(exc)}, status_code=401, headers={"WWW-Authenticate": "Bearer"})

    @app.exception_handler(ForbiddenError)
    async def on_forbidden(request: Request, exc: ForbiddenError) -> Response:
        if _wants_html(request):
            from app.web.pages import error_page

            return error_page(request, 403, "Not allowed", str(exc))
        return JSONResponse({"detail": str(exc)}, status_code=403)

    @app.exception_handler(RateLimitedError)
    async def on_rate_limited(_request: Request, exc: RateLimitedError) -> Response:
        return JSONResponse(
            {"detail": str(exc)}, status_code=429, headers={"Retry-After": str(exc.retry_after_s)}
        )
