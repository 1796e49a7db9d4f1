"""`Annotated` dependencies shared by the routers.

The dependencies every request passes through (the caller, the read session) are `async`: they
run in the event loop, where they are quick (one short read at most; WAL readers never wait for
a writer), so a request costs no thread hand-offs before its endpoint. Endpoints that can wait
(writes queue for the write lock, images are encoded) stay plain functions in the thread pool;
the hot reads (pair list, pair detail) are `async` too.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Annotated, Any

from fastapi import Depends, Request
from sqlmodel import Session

from app.auth import PUBLIC, check_role, needed_role, principal_of
from app.config import Settings
from app.db import get_engine
from app.image_store import ImageStore
from app.jobs.runner import Executor
from app.models import Role
from app.services.accounts import Principal
from app.services.errors import AuthRequiredError
from app.web.responses import run_read


async def app_settings(request: Request) -> Settings:
    """The settings the app was created with (`create_app(settings)`)."""
    return request.app.state.settings  # type: ignore[no-any-return]


SettingsDep = Annotated[Settings, Depends(app_settings)]


async def get_read_session() -> AsyncIterator[Session]:
    """One read session per request, opened lazily (no connection until the first query)."""
    with Session(get_engine()) as session:
        yield session


SessionDep = Annotated[Session, Depends(get_read_session)]


async def get_request_write_session() -> AsyncIterator[Session]:
    """A write session per request; its transactions (in the endpoint's thread) take the write lock."""
    with Session(get_engine(write=True)) as session:
        yield session


WriteSessionDep = Annotated[Session, Depends(get_request_write_session)]


async def image_store(settings: SettingsDep) -> ImageStore:
    """The app's image store: the frames, content-addressed, under the data directory."""
    return ImageStore(settings.store_dir)


ImageStoreDep = Annotated[ImageStore, Depends(image_store)]


async def current_user_id(request: Request) -> int | None:
    """The acting user's id; None until accounts exist (they replace this dependency)."""
    return getattr(request.state, "user_id", None)


UserIdDep = Annotated[int | None, Depends(current_user_id)]


async def get_executor(request: Request) -> Executor | None:
    return getattr(request.app.state, "executor", None)


ExecutorDep = Annotated[Executor | None, Depends(get_executor)]


SIGN_IN = "sign in first (POST /api/auth/login, or send 'Authorization: Bearer <token>')"


async def _principal(request: Request, settings: Settings) -> Principal | None:
    """Resolve the caller once per request (a short read of sessions/tokens), then reuse it; on
    PostgreSQL the read waits in the thread pool, not in the event loop (app.web.responses.run_read)."""
    if not hasattr(request.state, "principal"):
        with Session(get_engine()) as session:
            principal = await run_read(
                session, lambda: principal_of(request, session=session, settings=settings)
            )
        request.state.principal = principal
        request.state.user_id = principal.user_id if principal else None
    return request.state.principal  # type: ignore[no-any-return]


async def authorize(request: Request) -> None:
    """Every router is included with this: the route's role from app.auth.ROUTE_ROLES, or 401/403."""
    route = request.scope.get("route")
    path = getattr(route, "path", request.url.path)
    needed = needed_role(request.method, path)
    if needed == PUBLIC:
        return
    principal = await _principal(request, request.app.state.settings)
    if principal is None:
        raise AuthRequiredError(SIGN_IN)
    check_role(principal, needed)


async def current_principal(request: Request) -> Principal:
    principal = await _principal(request, request.app.state.settings)
    if principal is None:
        raise AuthRequiredError(SIGN_IN)
    return principal


PrincipalDep = Annotated[Principal, Depends(current_principal)]


async def actor_names(request: Request) -> dict[int, str]:
    """{the caller's user id: name}, to name the author of a box this request saved without a query
    (a write session's query after its commit would take the write lock again)."""
    principal = await _principal(request, request.app.state.settings)
    return {principal.user_id: principal.name} if principal and principal.user_id is not None else {}


ActorNamesDep = Annotated[dict[int, str], Depends(actor_names)]


def require_role(role: Role | str) -> Any:
    """`Depends` that answers 403 unless the caller has `role` or a higher one."""

    async def dependency(principal: PrincipalDep) -> Principal:
        check_role(principal, role)
        return principal

    return Depends(dependency)
