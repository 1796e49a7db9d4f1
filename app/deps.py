"""`Annotated` dependencies shared by the routers."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Depends, Request
from sqlmodel import Session

from app.auth import PUBLIC, AuthRequiredError, Principal, check_role, needed_role, principal_of
from app.config import Settings, get_settings
from app.db import get_engine, get_session, get_write_session
from app.jobs.runner import Executor
from app.models import Role

SettingsDep = Annotated[Settings, Depends(get_settings)]
SessionDep = Annotated[Session, Depends(get_session)]
WriteSessionDep = Annotated[Session, Depends(get_write_session)]


def current_user_id(request: Request) -> int | None:
    """The acting user's id; None until accounts exist (they replace this dependency)."""
    return getattr(request.state, "user_id", None)


UserIdDep = Annotated[int | None, Depends(current_user_id)]


def get_executor(request: Request) -> Executor | None:
    return getattr(request.app.state, "executor", None)


ExecutorDep = Annotated[Executor | None, Depends(get_executor)]


SIGN_IN = "sign in first (POST /api/auth/login, or send 'Authorization: Bearer <token>')"


def _principal(request: Request, settings: Settings) -> Principal | None:
    """Resolve the caller once per request (a short read of sessions/tokens), then reuse it."""
    if not hasattr(request.state, "principal"):
        with Session(get_engine()) as session:
            principal = principal_of(request, session=session, settings=settings)
        request.state.principal = principal
        request.state.user_id = principal.user_id if principal else None
    return request.state.principal  # type: ignore[no-any-return]


def authorize(request: Request, settings: SettingsDep) -> None:
    """Every router is included with this: the route's role from app.auth.ROUTE_ROLES, or 401/403."""
    route = request.scope.get("route")
    path = getattr(route, "path", request.url.path)
    needed = needed_role(request.method, path)
    if needed == PUBLIC:
        return
    principal = _principal(request, settings)
    if principal is None:
        raise AuthRequiredError(SIGN_IN)
    check_role(principal, needed)


def current_principal(request: Request, settings: SettingsDep) -> Principal:
    principal = _principal(request, settings)
    if principal is None:
        raise AuthRequiredError(SIGN_IN)
    return principal


PrincipalDep = Annotated[Principal, Depends(current_principal)]


def require_role(role: Role | str) -> Any:
    """`Depends` that answers 403 unless the caller has `role` or a higher one."""

    def dependency(principal: PrincipalDep) -> Principal:
        check_role(principal, role)
        return principal

    return Depends(dependency)
