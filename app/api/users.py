"""Users (admins only): list, add with a role, change role, password or active flag."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, status
from sqlalchemy import func, select, update
from sqlmodel import Session, col

from app.auth import create_user, hash_password, public_user
from app.core.errors import InputError
from app.models import AuthSession, Role, User, UserCreate, UserUpdate
from app.services.errors import ConflictError, NotFoundError
from app.web.deps import PrincipalDep, SessionDep, WriteSessionDep

router = APIRouter(prefix="/api/users", tags=["users"])


@router.get("")
def list_users(session: SessionDep) -> dict[str, Any]:
    users = session.execute(select(User).order_by(User.id)).scalars().all()  # type: ignore[arg-type]
    return {"data": [public_user(u) for u in users], "count": len(users)}


@router.post("", status_code=status.HTTP_201_CREATED)
def add_user(body: UserCreate, session: WriteSessionDep) -> dict[str, Any]:
    """Add a user; the answer holds the password (generated when none is sent), shown only here."""
    user, password = create_user(session=session, name=body.name, role=body.role, password=body.password)
    return {"user": public_user(user), "password": password}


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


@router.patch("/{user_id}")
def edit_user(
    user_id: int, body: UserUpdate, session: WriteSessionDep, _principal: PrincipalDep
) -> dict[str, Any]:
    return public_user(update_user(session=session, user_id=user_id, data=body))
