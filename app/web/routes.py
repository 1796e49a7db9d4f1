"""Every router of the app, in one place: the URL space on one screen."""

from __future__ import annotations

from fastapi import APIRouter, Depends, FastAPI

from app.api import (
    auth,
    boxes,
    dashboard,
    detectors,
    docs,
    exchange,
    history,
    images,
    jobs,
    pairs,
    surveys,
    users,
)
from app.web import pages
from app.web.deps import authorize

API_ROUTERS: list[APIRouter] = [
    surveys.router,  # /api/surveys
    pairs.router,  # /api/surveys/{id}/pairs, /api/pairs/{id}, /api/pairs/{id}/boxes
    images.router,  # /api/pairs/{id}/image/..., /api/pairs/{id}/thumb
    boxes.router,  # /api/boxes/{id}
    jobs.router,  # /api/jobs
    detectors.router,  # /api/models (the detectors)
    exchange.router,  # /api/jobs/{id}/download, /api/surveys/{id}/import
    dashboard.router,  # /api/surveys/{id}/dashboard, /api/dashboard
    history.router,  # /api/pairs/{id}/history, /api/revisions/{id}/restore
    auth.router,  # /api/auth/login, logout, me, password, tokens
    users.router,  # /api/users (admins)
    docs.router,  # /openapi.json, /docs, /redoc (signed in, like the API)
]


def include_routers(app: FastAPI) -> None:
    # Every route checks the caller's role (app.auth.ROUTE_ROLES; reads: viewer, writes: reviewer).
    guarded = [Depends(authorize)]
    for router in API_ROUTERS:
        app.include_router(router, dependencies=guarded)
    app.include_router(pages.router, dependencies=guarded)  # the HTML pages and /static
    app.include_router(auth.pages_router, dependencies=guarded)  # POST /login (form), /admin
