"""The FastAPI app: settings, migrations, the job executor, the routers and the error handlers."""

from __future__ import annotations

import ctypes
import logging
import os
import secrets
import signal
import sys
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI
from starlette.middleware.trustedhost import TrustedHostMiddleware

from app.auth import LocalTokenCookie
from app.config import Settings, get_settings
from app.web.responses import install_error_handlers
from app.web.routes import include_routers

log = logging.getLogger("knots")


class ServerTiming:
    """Adds `Server-Timing: app;dur=<ms>` to every answer: the server's own time, apart from queueing."""

    def __init__(self, app: Any) -> None:
        self.app = app

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start_s = time.perf_counter()

        async def timed_send(message: Any) -> None:
            if message["type"] == "http.response.start":
                elapsed_ms = (time.perf_counter() - start_s) * 1000
                headers = list(message.get("headers", []))
                headers.append((b"server-timing", f"app;dur={elapsed_ms:.1f}".encode()))
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, timed_send)


def create_app(settings: Settings | None = None, *, run_jobs: bool | None = None) -> FastAPI:
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        from app.migrate import upgrade_head

        settings.ensure_dirs()
        upgrade_head(settings.db_url)
        executor = None
        if settings.run_jobs if run_jobs is None else run_jobs:
            from app.jobs.runner import make_executor

            executor = make_executor(settings)
            executor.start()
        app.state.executor = executor
        try:
            yield
        finally:
            if executor is not None:
                executor.shutdown()

    app = FastAPI(
        title="KnOTS Studio",
        version="0.1.0",
        lifespan=lifespan,
        # Served by app.api.docs behind the login rule, not by FastAPI's public built-ins.
        openapi_url=None,
        docs_url=None,
        redoc_url=None,
        description="Auto-label forward-looking sonar from paired optical frames; review and export.",
    )

    app.state.settings = settings
    install_error_handlers(app)
    include_routers(app)
    app.add_middleware(ServerTiming)
    if not settings.auth:
        # Without login: a per-run token for changes (app.auth.check_local_write), handed to the pages.
        app.state.local_token = settings.local_token or secrets.token_urlsafe(32)
        app.add_middleware(LocalTokenCookie, token=app.state.local_token)
    hosts = settings.host_names()
    if hosts is not None:
        # Outermost: a request for another name (DNS rebinding) gets 400 before anything runs.
        app.add_middleware(TrustedHostMiddleware, allowed_hosts=hosts)
    return app


SUPERVISOR_ENV = "KNOTS_SUPERVISOR_PID"


def _exit_with_supervisor() -> None:
    """In a web process of `knots serve --web-workers N`: end when the supervisor dies, even by
    SIGKILL (Linux `PR_SET_PDEATHSIG`). An orphaned web process would keep the port and answer
    requests with no job dispatcher behind it, and a restarted server could not bind the port."""
    supervisor = os.environ.get(SUPERVISOR_ENV)
    if not supervisor or not sys.platform.startswith("linux"):
        return
    pr_set_pdeathsig = 1
    ctypes.CDLL(None).prctl(pr_set_pdeathsig, int(signal.SIGTERM))
    if os.getppid() != int(supervisor):  # the supervisor died before the line above
        os.kill(os.getpid(), signal.SIGTERM)


def app_factory() -> FastAPI:
    """For `uvicorn --factory app.web.main:app_factory` (each web process of `knots serve`)."""
    _exit_with_supervisor()
    return create_app()
