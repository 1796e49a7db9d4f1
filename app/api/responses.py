"""The JSON answer of the busiest reads: plain dicts encoded by orjson, without a validation pass, and
where those reads run (`run_read`).

Routes that return pydantic models keep FastAPI's own serialisation; the pair list and pair detail
build JSON-ready dicts straight from database rows and answer them with `FastJSONResponse`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import orjson
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse
from sqlmodel import Session

T = TypeVar("T")


class FastJSONResponse(JSONResponse):
    """orjson-encoded JSON (datetimes as ISO 8601, enums as their values, NaN as null)."""

    def render(self, content: Any) -> bytes:
        return orjson.dumps(content, option=orjson.OPT_NON_STR_KEYS)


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
