"""Login, logout, the signed-in user, own password, and own API tokens."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request, Response, status
from fastapi.responses import HTMLResponse, RedirectResponse
from pydantic import BaseModel, Field
from sqlmodel import Session

from app.auth import SESSION_COOKIE, clear_session_cookies, client_host, set_session_cookies
from app.core.errors import InputError
from app.models import ApiToken, ApiTokenPublic, Role, User
from app.services import accounts
from app.services.accounts import public_user
from app.services.errors import AuthRequiredError
from app.web.deps import PrincipalDep, SettingsDep, WriteSessionDep

router = APIRouter(prefix="/api/auth", tags=["auth"])


class LoginRequest(BaseModel):
    name: str = Field(min_length=1, max_length=200)
    password: str = Field(min_length=1, max_length=1000)


class TokenRequest(BaseModel):
    name: str = Field(default="script", max_length=200)


class PasswordChange(BaseModel):
    current: str = Field(max_length=1000)
    new: str = Field(min_length=8, max_length=1000)


def start_login(
    *, session: Session, settings: SettingsDep, request: Request, response: Response, name: str, password: str
) -> tuple[User, str]:
    """Check the password (rate limited), open a session and set its cookies; returns (user, csrf)."""
    user = accounts.login(
        session=session, settings=settings, client_host=client_host(request), name=name, password=password
    )
    token, csrf = accounts.create_session(session=session, user=user, ttl_s=settings.session_ttl_s)
    set_session_cookies(response, request, token, csrf, settings.session_ttl_s)
    return user, csrf


@router.post("/login")
def login_json(
    body: LoginRequest, request: Request, response: Response, session: WriteSessionDep, settings: SettingsDep
) -> dict[str, Any]:
    """Sign in: sets an HttpOnly session cookie and a CSRF cookie; send X-CSRF-Token on every write."""
    user, csrf = start_login(
        session=session,
        settings=settings,
        request=request,
        response=response,
        name=body.name,
        password=body.password,
    )
    return {"user": public_user(user), "csrf_token": csrf}


@router.post("/logout", status_code=status.HTTP_204_NO_CONTENT)
def logout(request: Request, session: WriteSessionDep, _principal: PrincipalDep) -> Response:
    token = request.cookies.get(SESSION_COOKIE)
    if token:
        accounts.end_session(session=session, token=token)
    response = Response(status_code=status.HTTP_204_NO_CONTENT)
    clear_session_cookies(response)
    return response


@router.get("/me")
def me(principal: PrincipalDep) -> dict[str, Any]:
    """The signed-in user: id, name, role and how they signed in (session, token or local)."""
    return {
        "id": principal.user_id,
        "name": principal.name,
        "role": principal.role.value,
        "via": principal.via,
    }


@router.put("/password", status_code=status.HTTP_204_NO_CONTENT)
def change_password(
    body: PasswordChange, request: Request, session: WriteSessionDep, principal: PrincipalDep
) -> Response:
    """Set a new password; every other browser session of the user ends (this one stays signed in)."""
    keep = request.cookies.get(SESSION_COOKIE) if principal.via == "session" else None
    accounts.change_own_password(
        session=session, user_id=principal.user_id, current=body.current, new=body.new, keep_session=keep
    )
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.get("/tokens", response_model=list[ApiTokenPublic])
def list_tokens(session: WriteSessionDep, principal: PrincipalDep) -> list[ApiToken]:
    return accounts.list_api_tokens(session=session, user_id=principal.user_id)


@router.post("/tokens", status_code=status.HTTP_201_CREATED)
def new_token(body: TokenRequest, session: WriteSessionDep, principal: PrincipalDep) -> dict[str, Any]:
    """A token for scripts (`Authorization: Bearer <token>`); shown in this answer only."""
    if principal.user_id is None:
        raise InputError("this account cannot hold tokens", field="name")
    plain, row = accounts.create_api_token(session=session, user_id=principal.user_id, name=body.name)
    return {"token": plain, **ApiTokenPublic.model_validate(row).model_dump(mode="json")}


@router.delete("/tokens/{token_id}", status_code=status.HTTP_204_NO_CONTENT)
def revoke_token(token_id: int, session: WriteSessionDep, principal: PrincipalDep) -> Response:
    """Revoke one of your tokens (an admin may revoke anyone's)."""
    accounts.revoke_api_token(session=session, token_id=token_id, by=principal)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


pages_router = APIRouter(include_in_schema=False)


@pages_router.post("/login")
async def login_form(request: Request, session: WriteSessionDep, settings: SettingsDep) -> Response:
    """The login form without JavaScript: sign in, then go back to `next` (a path on this server)."""
    form = await request.form()
    name, password = str(form.get("name", "")), str(form.get("password", ""))
    from app.web.pages import safe_next

    target = safe_next(str(form.get("next", "/")))
    response = RedirectResponse(target, status_code=status.HTTP_303_SEE_OTHER)
    try:
        start_login(
            session=session,
            settings=settings,
            request=request,
            response=response,
            name=name,
            password=password,
        )
    except AuthRequiredError as exc:
        from app.web.pages import render

        return render(request, "login.html", {"next": target}, status_code=401, error=str(exc))
    return response


@pages_router.get("/admin", response_class=HTMLResponse)
def admin_page(request: Request, principal: PrincipalDep) -> HTMLResponse:
    """Users and roles (admins), and the signed-in user's own API tokens."""
    from app.web.pages import render

    data = {
        "me": {"id": principal.user_id, "name": principal.name, "role": principal.role.value},
        "roles": [r.value for r in Role],
    }
    return render(request, "admin.html", data, nav="admin")
