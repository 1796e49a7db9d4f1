"""Every router of the app, in one place: the URL space on one screen."""

from __future__ import annotations

from fastapi import APIRouter, FastAPI

from app.api import boxes, dashboard, images, jobs, models, pairs, surveys

API_ROUTERS: list[APIRouter] = [
    surveys.router,  # /api/surveys
    pairs.router,  # /api/surveys/{id}/pairs, /api/pairs/{id}, /api/pairs/{id}/boxes
    images.router,  # /api/pairs/{id}/image/..., /api/pairs/{id}/thumb
    boxes.router,  # /api/boxes/{id}
    jobs.router,  # /api/jobs
    models.router,  # /api/models
    dashboard.router,  # /api/surveys/{id}/dashboard, /api/dashboard
]


def include_routers(app: FastAPI) -> None:
    for router in API_ROUTERS:
        app.include_router(router)
    try:
        from app import pages  # the HTML pages (and /static)
    except ImportError:
        return
    app.include_router(pages.router)
