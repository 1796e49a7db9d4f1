"""IOU dashboard: the paper's Table I, IOU histogram, IOU against range and review progress.

Automatic boxes are measured against the manual sonar boxes of the reference pairs (reviewed
pairs, or pairs with manual boxes). `compare=paper,default` also re-runs the transfer with
those presets on the reference pairs (in memory, nothing stored) so two runs sit side by side.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Query
from fastapi.concurrency import run_in_threadpool
from sqlmodel import Session

from app.db import get_engine
from app.services.dashboard import all_dashboards, compare_presets, survey_dashboard
from app.web.deps import ImageStoreDep
from app.web.responses import FastJSONResponse

router = APIRouter(tags=["dashboard"])


@router.get("/api/surveys/{survey_id}/dashboard")
async def read_dashboard(
    survey_id: int,
    store: ImageStoreDep,
    compare: str | None = Query(None, description="presets to re-run, e.g. paper,default"),
) -> dict[str, Any]:
    """Table I of the stored automatic boxes against the manual ones, with chart data."""
    names = compare_presets(compare)

    def work() -> FastJSONResponse:
        with Session(get_engine()) as session:
            dashboard = survey_dashboard(session=session, survey_id=survey_id, compare=names, store=store)
        # 20 000 reference pairs make 1.4 MB of JSON: FastAPI's encoder took 0.3-0.4 s of it, orjson 6 ms.
        return FastJSONResponse(dashboard.as_json())

    response = await run_in_threadpool(work)
    return response  # type: ignore[return-value]


@router.get("/api/dashboard")
async def read_all_dashboards(store: ImageStoreDep, compare: str | None = Query(None)) -> dict[str, Any]:
    """Every survey's dashboard and the tables over all surveys together."""
    names = compare_presets(compare)

    def work() -> FastJSONResponse:
        with Session(get_engine()) as session:
            return FastJSONResponse(all_dashboards(session=session, compare=names, store=store).as_json())

    response = await run_in_threadpool(work)
    return response  # type: ignore[return-value]
