"""The JSON answer of the busiest reads: plain dicts encoded by orjson, without a validation pass.

Routes that return pydantic models keep FastAPI's own serialisation; the pair list and pair detail
build JSON-ready dicts straight from database rows and answer them with `FastJSONResponse`.
"""

from __future__ import annotations

from typing import Any

import orjson
from fastapi.responses import JSONResponse


class FastJSONResponse(JSONResponse):
    """orjson-encoded JSON (datetimes as ISO 8601, enums as their values, NaN as null)."""

    def render(self, content: Any) -> bytes:
        return orjson.dumps(content, option=orjson.OPT_NON_STR_KEYS)
