"""Who is calling (a session cookie, a bearer token, or the local user) and the CSRF checks.

Who may call what is one table (`ROUTE_ROLES`) read by the `authorize` dependency that every router
is included with (app/web/routes.py), so a new route is covered by the method default without a change here.
The accounts behind them (users, passwords, login, sessions, tokens) are app.services.accounts.
"""

from __future__ import annotations

import hmac
from typing import Any
from urllib.parse import urlsplit

from fastapi import Request
from fastapi.responses import Response
from sqlmodel import Session

from app.config import Settings
from app.models import Role
from app.services.accounts import Principal, local_user, principal_of_session, principal_of_token
from app.services.errors import AuthRequiredError, ForbiddenError

SESSION_COOKIE = "knots_session"
CSRF_COOKIE = "knots_csrf"
CSRF_HEADER = "x-csrf-token"
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
LOOPBACK_HOSTS = frozenset({"127.0.0.1", "::1", "localhost"})
# Starlette's TestClient reports this peer; it never leaves the process.
IN_PROCESS_HOSTS = frozenset({"testclient"})
ROLE_RANK = {Role.viewer: 0, Role.reviewer: 1, Role.admin: 2}
PUBLIC = "public"

# (method, route path) -> the least role that may call it; PUBLIC needs no login. Everything else
# follows the method: reading needs `viewer`, changing needs `reviewer`.
ROUTE_ROLES: dict[tuple[str, str], str] = {
    ("POST", "/api/auth/login"): PUBLIC,
    ("GET", "/login"): PUBLIC,
    ("POST", "/login"): PUBLIC,
    ("GET", "/static/{rel:path}"): PUBLIC,
    ("HEAD", "/static/{rel:path}"): PUBLIC,
    # Own session and tokens: anyone signed in.
    ("POST", "/api/auth/logout"): Role.viewer,
    ("POST", "/logout"): Role.viewer,
    ("POST", "/api/auth/tokens"): Role.viewer,
    ("DELETE", "/api/auth/tokens/{token_id}"): Role.viewer,
    ("PUT", "/api/auth/password"): Role.viewer,
    # Viewers export; the job route itself demands `reviewer` for every other kind of job.
    ("POST", "/api/jobs"): Role.viewer,
    # Admins manage users and surveys.
    ("GET", "/api/users"): Role.admin,
    ("POST", "/api/users"): Role.admin,
    ("PATCH", "/api/users/{user_id}"): Role.admin,
    ("GET", "/admin"): Role.admin,
    ("POST", "/api/surveys"): Role.admin,
    ("DELETE", "/api/surveys/{survey_id}"): Role.admin,
    # A model file is code-adjacent (loaded weights-only, app.ml.yolo.read_checkpoint): admins only.
    ("POST", "/api/models"): Role.admin,
}


def role_allows(role: Role | str, needed: Role | str) -> bool:
    return ROLE_RANK[Role(role)] >= ROLE_RANK[Role(needed)]


def needed_role(method: str, path: str) -> str:
    """The least role for a route (its path template), or PUBLIC."""
    explicit = ROUTE_ROLES.get((method.upper(), path))
    if explicit is not None:
        return explicit
    return Role.viewer if method.upper() in SAFE_METHODS else Role.reviewer


def check_role(principal: Principal, needed: Role | str) -> None:
    if not role_allows(principal.role, needed):
        raise ForbiddenError(
            f"{principal.name} is a {principal.role.value}; this needs the "
            f"{Role(needed).value} role (ask an admin)"
        )


def client_host(request: Request) -> str:
    return request.client.host if request.client else ""


def set_session_cookies(response: Response, request: Request, token: str, csrf: str, ttl_s: float) -> None:
    secure = request.url.scheme == "https"
    response.set_cookie(
        SESSION_COOKIE, token, max_age=int(ttl_s), httponly=True, samesite="lax", secure=secure, path="/"
    )
    # Readable by the pages' script, which echoes it in the X-CSRF-Token header (double submit).
    response.set_cookie(
        CSRF_COOKIE, csrf, max_age=int(ttl_s), httponly=False, samesite="lax", secure=secure, path="/"
    )


def clear_session_cookies(response: Response) -> None:
    response.delete_cookie(SESSION_COOKIE, path="/")
    response.delete_cookie(CSRF_COOKIE, path="/")


def principal_of(request: Request, *, session: Session, settings: Settings) -> Principal | None:
    """Who sent the request (None: nobody signed in); checks CSRF on state-changing cookie requests."""
    if not settings.auth:
        host = client_host(request)
        if host not in LOOPBACK_HOSTS | IN_PROCESS_HOSTS:
            raise ForbiddenError(
                "this server runs without login (--no-auth) and answers loopback clients only"
            )
        if request.method.upper() not in SAFE_METHODS:
            check_local_write(request)
        user = local_user(session=session)
        return Principal(user.id, user.name, Role.admin, "local")
    authorization = request.headers.get("authorization", "")
    if authorization:
        scheme, _, token = authorization.partition(" ")
        if scheme.lower() != "bearer" or not token.strip():
            raise AuthRequiredError("the Authorization header must be 'Bearer <token>'")
        principal = principal_of_token(session, token.strip())
        if principal is None:
            raise AuthRequiredError(
                "unknown or revoked API token; create one on the admin page or with POST /api/auth/tokens"
            )
        return principal
    cookie = request.cookies.get(SESSION_COOKIE)
    if not cookie:
        return None
    principal = principal_of_session(session, cookie)
    if principal is None:
        return None
    if request.method.upper() not in SAFE_METHODS:
        sent = request.headers.get(CSRF_HEADER, "")
        if not sent or not hmac.compare_digest(sent, principal.csrf_token or ""):
            raise ForbiddenError("missing or wrong CSRF token (X-CSRF-Token header); reload the page")
    return principal


def check_local_write(request: Request) -> None:
    """Without login every loopback request acts as the local admin, so a change must come from this
    server's own pages or a local script: an `Origin` header, when sent, names this server, and the
    request carries the run's token in X-CSRF-Token (the pages echo the `knots_csrf` cookie,
    `LocalTokenCookie` sets it). A web page on another site can send neither."""
    origin = request.headers.get("origin")
    if origin is not None:
        served = request.headers.get("host", "").lower()
        if origin == "null" or urlsplit(origin).netloc.lower() != served:
            raise ForbiddenError(
                f"a change sent from another site ({origin}) is refused: this server runs without login "
                "(--no-auth) and takes changes from its own pages and local scripts only"
            )
    token = getattr(request.app.state, "local_token", None) or ""
    sent = request.headers.get(CSRF_HEADER, "")
    if not token or not sent or not hmac.compare_digest(sent, token):
        raise ForbiddenError(
            "this server runs without login (--no-auth): a change needs the run's token in the "
            "X-CSRF-Token header (the pages send it from the knots_csrf cookie; a script reads that "
            "cookie from any answer, or the token `knots serve` printed)"
        )


class LocalTokenCookie:
    """Without login: give loopback clients the run's token as the `knots_csrf` cookie (readable by the
    pages' script, SameSite=Strict), so the pages' writes carry it as they do the CSRF token."""

    def __init__(self, app: Any, token: str) -> None:
        self.app = app
        self.token = token
        self.header = f"{CSRF_COOKIE}={token}; Path=/; SameSite=Strict".encode()

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] != "http" or not self._needs_cookie(scope):
            await self.app(scope, receive, send)
            return

        async def with_cookie(message: Any) -> None:
            if message["type"] == "http.response.start":
                headers = [*message.get("headers", []), (b"set-cookie", self.header)]
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, with_cookie)

    def _needs_cookie(self, scope: Any) -> bool:
        from starlette.requests import cookie_parser

        client = scope.get("client") or ("",)
        if client[0] not in LOOPBACK_HOSTS | IN_PROCESS_HOSTS:
            return False
        raw = next((v for k, v in scope.get("headers", []) if k == b"cookie"), b"")
        return cookie_parser(raw.decode("latin-1")).get(CSRF_COOKIE) != self.token
