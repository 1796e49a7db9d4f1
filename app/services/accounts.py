"""Accounts: users and their rules, argon2 passwords, login with its rate limit, sessions and API tokens.

Everything here works on a session and plain values; the HTTP side (cookies, the CSRF check, who may
call which route) stays in app.auth.
"""

from __future__ import annotations

import hashlib
import secrets
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError
from sqlalchemy import delete, func, select, update
from sqlmodel import Session, col

from app.config import Settings
from app.core.errors import InputError
from app.models import ApiToken, AuthSession, LoginFailure, Role, User, UserUpdate, utcnow
from app.services.errors import AuthRequiredError, ConflictError, NotFoundError, RateLimitedError

LOCAL_USER = "local"
TOKEN_PREFIX = "knots_"
# How often a token's last_used_at is written: each write takes SQLite's single write lock.
TOKEN_TOUCH_S = 300.0

_hasher = PasswordHasher()
# Verified against when the name is unknown, so a wrong name costs as long as a wrong password.
_DUMMY_HASH = _hasher.hash("not a password of anyone")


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


def public_user(user: User) -> dict[str, Any]:
    return {
        "id": user.id,
        "name": user.name,
        "role": user.role.value,
        "active": user.active,
        "version": user.version,
        "created_at": user.created_at.isoformat(),
    }


# ---- users ---------------------------------------------------------------------------------------


def list_users(*, session: Session) -> list[User]:
    return list(session.execute(select(User).order_by(col(User.id))).scalars().all())


def user_named(*, session: Session, name: str) -> User:
    """The user of that name (any case, as at login), or an InputError naming the CLI's list."""
    user = session.execute(
        select(User).where(func.lower(col(User.name)) == name.strip().lower())
    ).scalar_one_or_none()
    if user is None:
        raise InputError(f"no user named {name!r}; see knots users list", field="name")
    return user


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


def _admins_left(session: Session, *, without: int) -> int:
    return int(
        session.execute(
            select(func.count())
            .select_from(User)
            .where(
                col(User.role) == Role.admin,
                col(User.active).is_(True),
                col(User.id) != without,
                col(User.password_hash).is_not(None),
            )
        ).scalar_one()
    )  # type: ignore[union-attr]


def update_user(*, session: Session, user_id: int, data: UserUpdate) -> User:
    """Change a user at `data.version` (stale -> 409 with the current user); never the last admin away."""
    user = session.get(User, user_id)
    if user is None:
        raise NotFoundError(f"user {user_id} not found; list users at GET /api/users")
    if data.version != user.version:
        raise ConflictError(
            f"user {user.name!r} was changed meanwhile (your version {data.version}, current "
            f"{user.version}); reload and try again",
            public_user(user),
        )
    demoted = data.role is not None and data.role != Role.admin
    disabled = data.active is False
    if user.role == Role.admin and (demoted or disabled) and _admins_left(session, without=user_id) == 0:
        raise InputError(f"{user.name!r} is the last admin; make someone else admin first", field="role")
    values: dict[str, Any] = {}
    if data.role is not None:
        values["role"] = data.role
    if data.active is not None:
        values["active"] = data.active
    if data.password is not None:
        values["password_hash"] = hash_password(data.password)
    result = session.execute(
        update(User)
        .where(col(User.id) == user_id, col(User.version) == data.version)
        .values(**values, version=User.version + 1)
    )  # type: ignore[arg-type]
    if result.rowcount != 1:  # type: ignore[attr-defined]
        session.rollback()
        session.refresh(user)
        raise ConflictError(
            f"user {user.name!r} was changed meanwhile; reload and try again", public_user(user)
        )
    if disabled or data.password is not None:
        # A disabled account or a new password ends the account's open browser sessions.
        session.execute(AuthSession.__table__.delete().where(AuthSession.user_id == user_id))  # type: ignore[attr-defined]
    session.commit()
    session.refresh(user)
    return user


def change_own_password(
    *, session: Session, user_id: int | None, current: str, new: str, keep_session: str | None
) -> None:
    """Set a new password after checking the current one; every browser session but `keep_session` ends."""
    user = session.get(User, user_id) if user_id is not None else None
    current_hash = user.password_hash if user is not None else None
    session.commit()  # the slow hashes run outside the write lock
    if user is None or not verify_password(current_hash, current):
        raise InputError("the current password is wrong", field="current")
    new_hash = hash_password(new)
    session.execute(
        update(User).where(col(User.id) == user.id).values(password_hash=new_hash, version=User.version + 1)
    )
    others = delete(AuthSession).where(col(AuthSession.user_id) == user.id)
    if keep_session:
        others = others.where(col(AuthSession.token_hash) != digest(keep_session))
    session.execute(others)
    session.commit()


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


def login(*, session: Session, settings: Settings, client_host: str, name: str, password: str) -> User:
    """Check a name and password, rate limited per name and per client address; returns the user."""
    keys = [f"user:{name.strip().lower()}", f"ip:{client_host}"]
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


def list_api_tokens(*, session: Session, user_id: int | None) -> list[ApiToken]:
    return list(
        session.execute(
            select(ApiToken).where(col(ApiToken.user_id) == user_id).order_by(col(ApiToken.id))
        ).scalars()
    )


def revoke_api_token(*, session: Session, token_id: int, by: Principal) -> None:
    """Delete a token of `by`'s own (an admin may revoke anyone's); others' tokens read as missing."""
    row = session.get(ApiToken, token_id)
    if row is None or (row.user_id != by.user_id and by.role != Role.admin):
        raise NotFoundError(f"token {token_id} not found; list yours at GET /api/auth/tokens")
    session.delete(row)
    session.commit()


def _aware(moment: datetime) -> datetime:
    return moment if moment.tzinfo else moment.replace(tzinfo=UTC)


def principal_of_token(session: Session, token: str) -> Principal | None:
    """The active user an API token belongs to, or None for an unknown or revoked one."""
    # Plain columns, not ORM objects: every API request comes through here.
    row = session.execute(
        select(
            col(ApiToken.id),
            col(ApiToken.last_used_at),
            col(User.id),
            col(User.name),
            col(User.role),
            col(User.active),
        )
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


def principal_of_session(session: Session, token: str) -> Principal | None:
    """The active user of an unexpired browser session, with its CSRF token, or None."""
    row = session.execute(
        select(
            col(AuthSession.expires_at),
            col(AuthSession.csrf_token),
            col(User.id),
            col(User.name),
            col(User.role),
            col(User.active),
        )
        .join(User, col(User.id) == col(AuthSession.user_id))
        .where(col(AuthSession.token_hash) == digest(token))
    ).first()
    if row is None or not row[5] or _aware(row[0]) < utcnow():
        return None
    _, csrf_token, user_id, name, role, _ = row
    return Principal(user_id, name, Role(role), "session", csrf_token)
