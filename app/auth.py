"""Accounts: argon2 password hashes, browser sessions, API tokens hashed at rest, CSRF, login rate limits.

Who may call what is one table (`ROUTE_ROLES`) read by the `authorize` dependency that every router
is included with (app/web/routes.py), so a new route is covered by the method default without a change here.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any
from urllib.parse import urlsplit

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError
from fastapi import Request
from fastapi.responses import Response
from sqlalchemy import delete, func, select, update
from sqlmodel import Session, col

from app.config import Settings
from app.core.errors import InputError, KnotsError
from app.models import ApiToken, AuthSession, LoginFailure, Role, User, utcnow

SESSION_COOKIE = "knots_session"
CSRF_COOKIE = "knots_csrf"
CSRF_HEADER = "x-csrf-token"
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
LOOPBACK_HOSTS = frozenset({"127.0.0.1", "::1", "localhost"})
# Starlette's TestClient reports this peer; it never leaves the process.
IN_PROCESS_HOSTS = frozenset({"testclient"})
LOCAL_USER = "local"
TOKEN_PREFIX = "knots_"
ROLE_RANK = {Role.viewer: 0, Role.reviewer: 1, Role.admin: 2}
PUBLIC = "public"
# How often a token's last_used_at is written: each write takes SQLite's single write lock.
TOKEN_TOUCH_S = 300.0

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

_hasher = PasswordHasher()
# Verified against when the name is unknown, so a wrong name costs as long as a wrong password.
_DUMMY_HASH = _hasher.hash("not a password of anyone")


class AuthRequiredError(KnotsError):
    """No valid session or token (401)."""


class ForbiddenError(KnotsError):
    """Signed in, but the role does not allow this, or a CSRF check failed (403)."""


class RateLimitedError(KnotsError):
    """Too many failed logins (429)."""

    def __init__(self, message: str, retry_after_s: int) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


@dataclass(frozen=True)
class Principal:
    """Who is acting: a user and how they proved it (`session`, `token`, or `local` without login)."""

    user_id: int | None
    name: str
    role: Role
    via: str
    csrf_token: str | None = None


def hash_password(password: str) -> str:
    return _hasher.hash(password)


def verify_password(password_hash: str | None, password: str) -> bool:
    try:
        return _hasher.verify(password_hash or _DUMMY_HASH, password) and password_hash is not None
    except (VerifyMismatchError, VerificationError, InvalidHashError):
        return False


def generate_password() -> str:
    return secrets.token_urlsafe(12)


def digest(token: str) -> str:
    """SHA-256 of a random token: enough at rest, since tokens carry 256 bits, unlike passwords."""
    return hashlib.sha256(token.encode()).hexdigest()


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


# ---- users ---------------------------------------------------------------------------------------


def create_user(
    *, session: Session, name: str, role: Role | str, password: str | None = None
) -> tuple[User, str]:
    """Add a user; returns the user and the password (generated when none is given)."""
    name = name.strip()
    if not name or len(name) > 200:
        raise InputError("a user name needs 1 to 200 characters", field="name")
    try:
        role = Role(role)
    except ValueError:
        raise InputError(f"unknown role {role!r}; use admin, reviewer or viewer", field="role") from None
    if (
        session.execute(select(col(User.id)).where(func.lower(col(User.name)) == name.lower())).first()
        is not None
    ):
        raise InputError(f"a user named {name!r} already exists", field="name")
    password = password or generate_password()
    if len(password) < 8:
        raise InputError("a password needs at least 8 characters", field="password")
    user = User(name=name, role=role, password_hash=hash_password(password))
    session.add(user)
    session.commit()
    session.refresh(user)
    return user, password


def ensure_first_admin(*, session: Session, name: str = "admin") -> tuple[str, str] | None:
    """With no account that can sign in yet, create an admin; returns (name, password) to print once."""
    has_login = session.execute(select(col(User.id)).where(col(User.password_hash).is_not(None))).first()
    if has_login is not None:
        return None
    while session.execute(select(col(User.id)).where(col(User.name) == name)).first() is not None:
        name = f"{name}-{secrets.token_hex(2)}"
    _, password = create_user(session=session, name=name, role=Role.admin)
    return name, password


def local_user(*, session: Session) -> User:
    """The account that acts when the server runs without login (`--no-auth` on loopback)."""
    user = session.execute(select(User).where(col(User.name) == LOCAL_USER)).scalar_one_or_none()
    if user is None:
        user = User(name=LOCAL_USER, role=Role.admin, password_hash=None)
        session.add(user)
        session.commit()
        session.refresh(user)
    return user


# ---- login rate limit ----------------------------------------------------------------------------


class LoginLimiter:
    """Failed logins per user name and per client address in a sliding window.

    The failures are rows of `login_failure`, so every server process (`--web-workers`) counts the
    same attempts; times are wall-clock seconds so that processes compare them. The methods run in
    the caller's session: `failed` and `succeeded` commit.
    """

    def __init__(self, max_failures: int, window_s: float) -> None:
        self.max_failures = max_failures
        self.window_s = window_s

    def limit(self, key: str) -> int:
        # The address gets more room than a name: several people may share one NAT.
        return self.max_failures * (4 if key.startswith("ip:") else 1)

    def check(self, session: Session, keys: list[str]) -> None:
        now = time.time()
        rows = session.execute(
            select(col(LoginFailure.key), func.count(), func.min(col(LoginFailure.at_s)))
            .where(col(LoginFailure.key).in_(keys), col(LoginFailure.at_s) >= now - self.window_s)
            .group_by(col(LoginFailure.key))
        ).all()
        for key, count, oldest_s in sorted(rows, key=lambda row: keys.index(row[0])):
            if count >= self.limit(key):
                retry_s = max(1, int(self.window_s - (now - oldest_s)) + 1)
                raise RateLimitedError(f"too many failed logins; try again in {retry_s} s", retry_s)

    def failed(self, session: Session, keys: list[str]) -> None:
        now = time.time()
        # Rows past the window count for nobody: prune them with each new failure.
        session.execute(delete(LoginFailure).where(col(LoginFailure.at_s) < now - self.window_s))
        session.add_all([LoginFailure(key=key, at_s=now) for key in keys])
        session.commit()

    def succeeded(self, session: Session, keys: list[str]) -> None:
        names = [key for key in keys if not key.startswith("ip:")]
        session.execute(delete(LoginFailure).where(col(LoginFailure.key).in_(names)))
        session.commit()


def login_limiter(settings: Settings) -> LoginLimiter:
    return LoginLimiter(settings.login_max_failures, settings.login_window_s)


def client_host(request: Request) -> str:
    return request.client.host if request.client else ""


def login(*, session: Session, settings: Settings, request: Request, name: str, password: str) -> User:
    """Check a name and password, with rate limiting; returns the user or raises."""
    keys = [f"user:{name.strip().lower()}", f"ip:{client_host(request)}"]
    limiter = login_limiter(settings)
    limiter.check(session, keys)
    user = session.execute(
        select(User).where(func.lower(User.name) == name.strip().lower())
    ).scalar_one_or_none()
    password_hash, active = (user.password_hash, user.active) if user else (None, False)
    # End the transaction before the slow hash: a write session would hold the write lock through it.
    session.commit()
    ok = verify_password(password_hash, password)
    if user is None or not ok or not active:
        limiter.failed(session, keys)
        raise AuthRequiredError("wrong user name or password")
    limiter.succeeded(session, keys)
    if _hasher.check_needs_rehash(password_hash):  # type: ignore[arg-type]
        user.password_hash = hash_password(password)
        session.add(user)
        session.commit()
    return user


# ---- sessions and tokens -------------------------------------------------------------------------


def create_session(*, session: Session, user: User, ttl_s: float) -> tuple[str, str]:
    """Start a browser session; returns (cookie token, CSRF token)."""
    token, csrf = secrets.token_urlsafe(32), secrets.token_urlsafe(24)
    session.execute(delete(AuthSession).where(AuthSession.expires_at < utcnow()))  # type: ignore[arg-type]
    session.add(
        AuthSession(
            token_hash=digest(token),
            user_id=user.id,  # type: ignore[arg-type]
            csrf_token=csrf,  # type: ignore[arg-type]
            expires_at=utcnow() + timedelta(seconds=ttl_s),
        )
    )
    session.commit()
    return token, csrf


def end_session(*, session: Session, token: str) -> None:
    session.execute(delete(AuthSession).where(AuthSession.token_hash == digest(token)))  # type: ignore[arg-type]
    session.commit()


def create_api_token(*, session: Session, user_id: int, name: str) -> tuple[str, ApiToken]:
    """A new token for scripts; the plain text is returned once and never stored."""
    name = name.strip() or "token"
    plain = TOKEN_PREFIX + secrets.token_urlsafe(32)
    row = ApiToken(user_id=user_id, name=name[:200], prefix=plain[:12], token_hash=digest(plain))
    session.add(row)
    session.commit()
    session.refresh(row)
    return plain, row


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


def _aware(moment: datetime) -> datetime:
    return moment if moment.tzinfo else moment.replace(tzinfo=UTC)


def _from_token(session: Session, token: str) -> Principal | None:
    # Plain columns, not ORM objects: every API request comes through here.
    row = session.execute(
        select(col(ApiToken.id), col(ApiToken.last_used_at), col(User.id), col(User.name), col(User.role),
               col(User.active))
        .join(User, col(User.id) == col(ApiToken.user_id))
        .where(col(ApiToken.token_hash) == digest(token))
    ).first()
    if row is None or not row[5]:
        return None
    token_id, last_used_at, user_id, name, role, _ = row
    now = utcnow()
    if last_used_at is None or (now - _aware(last_used_at)).total_seconds() > TOKEN_TOUCH_S:
        # Off the request path: the write may wait for the write lock, the answer must not.
        _BACKGROUND.submit(_touch_token, token_id, now)
    return Principal(user_id, name, Role(role), "token")


# One thread for best-effort bookkeeping writes (a token's last use).
_BACKGROUND = ThreadPoolExecutor(max_workers=1, thread_name_prefix="knots-auth")


def _touch_token(token_id: int, now: datetime) -> None:
    """Note when a token was last used: best effort, in its own write transaction."""
    from sqlalchemy.exc import OperationalError

    from app.db import get_engine

    try:
        with Session(get_engine(write=True)) as session:
            stmt = update(ApiToken).where(ApiToken.id == token_id).values(last_used_at=now)  # type: ignore[arg-type]
            session.execute(stmt)
            session.commit()
    except OperationalError:
        pass  # a busy database must not fail the request the token came with


def _from_cookie(session: Session, token: str) -> Principal | None:
    row = session.execute(
        select(col(AuthSession.expires_at), col(AuthSession.csrf_token), col(User.id), col(User.name),
               col(User.role), col(User.active))
        .join(User, col(User.id) == col(AuthSession.user_id))
        .where(col(AuthSession.token_hash) == digest(token))
    ).first()
    if row is None or not row[5] or _aware(row[0]) < utcnow():
        return None
    _, csrf_token, user_id, name, role, _ = row
    return Principal(user_id, name, Role(role), "session", csrf_token)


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
        principal = _from_token(session, token.strip())
        if principal is None:
            raise AuthRequiredError(
                "unknown or revoked API token; create one on the admin page or with POST /api/auth/tokens"
            )
        return principal
    cookie = request.cookies.get(SESSION_COOKIE)
    if not cookie:
        return None
    principal = _from_cookie(session, cookie)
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


def public_user(user: User) -> dict[str, Any]:
    return {
        "id": user.id,
        "name": user.name,
        "role": user.role.value,
        "active": user.active,
        "version": user.version,
        "created_at": user.created_at.isoformat(),
    }
